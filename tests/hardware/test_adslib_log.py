"""The ADS library's log lines routed into trusbot's logger; everything else on stderr left as it was.

Each case runs in a fresh Python process: the routing takes the process's descriptor 2, which a
test process's capture owns.
"""

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("pyads")

from trusbot.drivers.adslib_log import parse_library_line


def _run(body: str) -> subprocess.CompletedProcess:
    code = textwrap.dedent("""
        import logging, os, sys
        logging.basicConfig(stream=sys.stderr, level=logging.DEBUG, format="LOG %(name)s %(levelname)s %(message)s")
        from trusbot.drivers.adslib_log import route_library_log, sync_library_log
        assert route_library_log() and route_library_log()  # idempotent
    """) + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def test_library_lines_go_to_the_logger_and_other_output_passes_unchanged():
    r = _run("""
        os.write(2, b"2026-12-19T23:03:12+0000 Error: write frame failed with error: Broken pipe\\n")  # as AdsLib does
        os.write(2, b"2026-12-19T23:03:12+0000 Info: connection closed by remote\\n")
        os.write(2, b"a line of another C library\\n")
        print("a line of Python", file=sys.stderr)
        sync_library_log()
        logging.getLogger("trusbot").warning("after the sync")
    """)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert "LOG trusbot.ads.library INFO Error: write frame failed with error: Broken pipe" in lines
    assert "LOG trusbot.ads.library DEBUG Info: connection closed by remote" in lines
    assert "a line of another C library" in lines and "a line of Python" in lines
    assert lines[-1] == "LOG trusbot WARNING after the sync"  # the sync: every library line logged before it
    assert not [line for line in lines if line.startswith("2026-12-19T")], lines  # none raw
    assert not r.stdout


def test_lines_of_python_and_of_the_library_are_never_split_by_each_other():
    """Before: Python's stderr wrote print's text and its newline apart, and a library line the
    reader logged meanwhile landed between them (seen under load)."""
    r = _run("""
        for i in range(300):
            os.write(2, b"2026-12-19T23:03:12+0000 Warning: line %d of the library\\n" % i)
            print("line", i, "of Python", file=sys.stderr)
        sync_library_log()
    """)
    lines = r.stderr.splitlines()
    assert sorted(lines) == sorted([f"line {i} of Python" for i in range(300)]
                                   + [f"LOG trusbot.ads.library INFO Warning: line {i} of the library"
                                      for i in range(300)]), r.stderr


def test_what_c_code_writes_just_before_exit_is_not_lost():
    r = _run("""
        os.write(2, b"last words of a C library\\n")
        os.write(2, b"2026-12-19T23:03:12+0000 Warning: Socket(): connect failed\\n")
    """)
    assert r.returncode == 0, r.stderr
    assert "last words of a C library" in r.stderr.splitlines()
    assert "LOG trusbot.ads.library INFO Warning: Socket(): connect failed" in r.stderr.splitlines()


def test_a_process_whose_stderr_is_not_descriptor_2_is_left_alone(capsys):
    from trusbot.drivers import adslib_log
    assert not adslib_log.route_library_log()  # pytest's capture: sys.stderr is not descriptor 2
    assert not adslib_log.library_log_routed() and adslib_log.sync_library_log()


@pytest.mark.parametrize("line, expected", [
    ("2026-12-19T23:03:12+0000 Warning: Socket(): connect failed", (20, "Warning: Socket(): connect failed")),
    ("2026-12-19T23:03:12-0130 Verbose: x\n", (10, "Verbose: x")),
    ("2026-12-19T23:03:12+0000 Fatal: x", None),
    ("Warning: Socket(): connect failed", None),
    ("trusbot: error: cannot reach the PLC", None),
])
def test_library_lines_are_told_from_others(line, expected):
    assert parse_library_line(line) == expected
