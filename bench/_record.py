"""Write a benchmark's section into bench/RESULTS.md, with the machine and date."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).with_name("RESULTS.md")


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numpy {np.__version__}, {platform.system()} {platform.machine()}")


def record(section: str, command: str, body: str) -> None:
    """Replace (or append) the section called ``section`` in RESULTS.md."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    block = (f"<!-- {section} -->\n## {section}\n\n"
             f"Command: `{command}`  \nMachine: {machine()}  \nDate: {stamp}\n\n{body.strip()}\n"
             f"<!-- /{section} -->\n")
    text = RESULTS.read_text() if RESULTS.exists() else (
        "# Benchmark results\n\nWritten by the scripts in `bench/`; each section is replaced "
        "when its script runs again. Timings are wall-clock on a shared machine: compare ratios "
        "within one run.\n\n")
    pattern = re.compile(rf"<!-- {re.escape(section)} -->.*?<!-- /{re.escape(section)} -->\n", re.S)
    text = pattern.sub(lambda m: block, text) if pattern.search(text) else text + "\n" + block
    RESULTS.write_text(text)
    print(block)
