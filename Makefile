# make demo: set up .venv if needed, run the paper's experiment on the digital twin.
# make test: set up .venv if needed, run the test suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,slicer]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trusbot demo --out trusbot-demo

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python bench/kinematics.py

clean:
	rm -rf $(VENV) trusbot-demo
