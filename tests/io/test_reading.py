"""Reading mechanics: bounded sizes, regular files only, UTF-8 with positions, JSON/TOML bounds.

Every case is a user mistake that used to end in an internal error, an endless read or a
blocked process; each must now be a DataFileError naming the file (and line where there is one).
"""

import os
import threading

import pytest

from trusbot.errors import DataFileError
from trusbot.io import read_calibration, read_stage_csv
from trusbot.io import table
from trusbot.io.reading import (MAX_CSV_BYTES, MAX_INT_DIGITS, MAX_NESTING, load_json, load_toml,
                                read_bytes)
from trusbot.io.geometry_file import read_geometry

HEADER = "theta1_rad,theta2_rad,x_mm,y_mm\n"
ROWS = "".join(f"{0.1 * i},{0.1 * i + 0.7},{i}.5,-{i}\n" for i in range(8))


def test_dev_zero_is_refused_not_read_forever():
    with pytest.raises(DataFileError, match="/dev/zero: is a device, not a regular file"):
        read_stage_csv("/dev/zero")


def test_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "poses.csv"
    os.mkfifo(fifo)
    outcome = []

    def read():
        try:
            read_stage_csv(fifo)
        except DataFileError as exc:
            outcome.append(str(exc))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout=10)
    if reader.is_alive():  # unblock the reader (the old behaviour) before failing
        with open(fifo, "w"):
            pass
        reader.join(timeout=10)
        pytest.fail("reading a FIFO blocked")
    assert outcome and "is a FIFO (named pipe), not a regular file" in outcome[0]


def test_folder_is_refused(tmp_path):
    with pytest.raises(DataFileError, match="is a folder, not a regular file"):
        read_calibration(tmp_path)


def test_file_larger_than_the_bound_is_refused_unread(tmp_path):
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:  # sparse: costs no disk
        f.truncate(MAX_CSV_BYTES + 1)
    with pytest.raises(DataFileError, match="is larger than 32 MiB, the most trusbot reads"):
        read_stage_csv(big)


def test_file_growing_past_the_bound_while_read(tmp_path, monkeypatch):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x" * 100)
    with pytest.raises(DataFileError, match="larger than 99 bytes"):
        read_bytes(path, max_bytes=99)
    assert read_bytes(path, max_bytes=100) == b"x" * 100


def test_too_many_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(table, "MAX_CSV_ROWS", 5)
    path = tmp_path / "s.csv"
    path.write_text(HEADER + ROWS)
    with pytest.raises(DataFileError, match=r"line 7: more than 5 rows"):
        read_stage_csv(path)


def test_field_over_the_csv_limit_names_its_line(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(HEADER + ROWS[:30] + "1" * 140_000 + "," + ROWS[30:])
    with pytest.raises(DataFileError, match=r"s.csv, line \d+: .*a field is longer than 131072"):
        read_stage_csv(path)


@pytest.mark.parametrize("reader,text,name", [
    (read_stage_csv, HEADER + ROWS + "0.1,0.8,1,2,café\n", "s.csv"),
    (read_calibration, '{"schema": "trusbot/calibration-1",\n "note": "café"}', "c.json"),
    (read_geometry, "# geometry\n[top]\nr_mm = 18.0  # café\n", "g.toml"),
])
def test_latin1_files_name_line_and_column(tmp_path, reader, text, name):
    path = tmp_path / name
    path.write_bytes(text.encode("latin-1"))
    lines = text.splitlines()
    line = next(i for i, s in enumerate(lines) if "é" in s)
    column = lines[line].index("é") + 1
    with pytest.raises(DataFileError, match=rf"line {line + 1}: byte 0xe9 at column {column} is "
                       "not UTF-8"):
        reader(path)


def test_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "s.csv"
    path.write_bytes(b"\xef\xbb\xbf" + (HEADER + ROWS).encode())
    assert len(read_stage_csv(path)) == 8


def test_400_digit_integer_in_json(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"schema": "trusbot/calibration-1",\n "assembly": {"dx_t": ' + "9" * 400 + "}}")
    with pytest.raises(DataFileError, match=rf"line 2: an integer of 400 digits; numbers have at "
                       rf"most {MAX_INT_DIGITS} digits \(at column 23\)"):
        read_calibration(path)


def test_5000_digit_integer_in_json_and_toml(tmp_path):
    (tmp_path / "c.json").write_text('{"a": -' + "1" * 5000 + "}")
    with pytest.raises(DataFileError, match="an integer of 5000 digits"):
        load_json(tmp_path / "c.json")
    (tmp_path / "g.toml").write_text("[top]\nr_mm = " + "1" * 5000 + "\n")
    with pytest.raises(DataFileError, match="more than 100 digits"):
        load_toml(tmp_path / "g.toml")


def test_400_digit_integer_in_toml(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("[top]\nr_mm = " + "1" * 400 + "\n")
    with pytest.raises(DataFileError, match=r"top.r_mm is an integer of 400 digits"):
        read_geometry(path)


def test_deep_json(tmp_path):
    path = tmp_path / "c.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DataFileError, match=rf"line 1: nested deeper than {MAX_NESTING} levels "
                       rf"\(at column {MAX_NESTING + 1}\)"):
        read_calibration(path)
    # brackets inside strings are text, not nesting
    path.write_text('{"schema": "trusbot/calibration-1", "note": "' + "[" * 1000 + '"}')
    assert read_calibration(path).meta["note"] == "[" * 1000


def test_deep_toml(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(DataFileError, match="nested deeper than"):
        read_geometry(path)


def test_repeated_json_key_is_refused(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"schema": "trusbot/calibration-1", "assembly": {"dx_t": 1, "dx_t": 2}}')
    with pytest.raises(DataFileError, match='key "dx_t" appears twice'):
        read_calibration(path)


def test_invalid_json_and_toml_give_line_and_column(tmp_path):
    (tmp_path / "c.json").write_text('{"schema": "trusbot/calibration-1",\n  "stages": [}')
    with pytest.raises(DataFileError, match=r"line 2: not valid JSON: .* \(at column 14\)"):
        read_calibration(tmp_path / "c.json")
    (tmp_path / "g.toml").write_text("[top]\nr_mm = = 3\n")
    with pytest.raises(DataFileError, match=r"g.toml, line 2: not valid TOML: .*\(at column 8\)"):
        read_geometry(tmp_path / "g.toml")
