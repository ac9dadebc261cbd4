"""Atomic writes: normal permissions, links written through, no temporary file left, no
truncated output even when the writer is killed."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from trusbot.errors import DataFileError, OutputFileError
from trusbot.io import write_calibration, write_stage_csv, write_text_atomic
from trusbot.io.atomic import atomic_writer, new_file_mode
from trusbot.io.measurements import StageData
from trusbot.params import Calibration


@pytest.fixture
def umask():
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask):
        os.umask(mask)
    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_new_file_gets_the_umask_mode_not_0600(tmp_path, umask, mask, mode):
    umask(mask)
    assert new_file_mode() == mode
    write_text_atomic(tmp_path / "a.json", "{}\n")
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == mode
    write_calibration(tmp_path / "c.json", Calibration())
    assert (tmp_path / "c.json").stat().st_mode & 0o777 == mode


def test_replaced_file_keeps_its_mode_and_group(tmp_path, umask):
    umask(0o077)
    path = tmp_path / "shared.csv"
    path.write_text("old\n")
    os.chmod(path, 0o664)
    group = os.getgid() if os.geteuid() != 0 else 4242
    os.chown(path, -1, group)
    import numpy as np
    write_stage_csv(path, StageData(np.zeros((2, 2)), np.ones((2, 2))))
    st = path.stat()
    assert st.st_mode & 0o777 == 0o664
    assert st.st_gid == group
    assert path.read_text().startswith("theta1_rad,")


def test_symlinked_output_is_written_through(tmp_path):
    target = tmp_path / "real" / "cal.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "cal.json"
    link.symlink_to(target)
    write_calibration(link, Calibration())
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert '"schema"' in target.read_text()
    assert not list(tmp_path.rglob(".*.tmp"))


def test_interrupted_write_leaves_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.csv"
    path.write_text("old contents\n")
    with pytest.raises(KeyboardInterrupt), atomic_writer(path) as handle:
        handle.write(b"half of the new")
        raise KeyboardInterrupt
    assert path.read_text() == "old contents\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_failed_rename_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "out.csv"

    def refuse(*_):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OutputFileError, match="No space left on device"):
        write_text_atomic(path, "x")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder_is_a_data_file_error(tmp_path, monkeypatch):
    import tempfile

    def denied(*_, **__):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(DataFileError, match="cannot write in folder .*Permission denied"):
        write_text_atomic(tmp_path / "a.csv", "x")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_read_only_folder(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(DataFileError, match="Permission denied"):
            write_text_atomic(folder / "a.csv", "x")
    finally:
        folder.chmod(0o755)


def test_special_files_and_folders_are_not_replaced(tmp_path):
    with pytest.raises(OutputFileError, match="is a device, not a regular file"):
        write_text_atomic("/dev/null", "x")
    assert Path("/dev/null").is_char_device()
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputFileError, match="FIFO"):
        write_text_atomic(fifo, "x")
    with pytest.raises(OutputFileError, match="is a folder"):
        write_text_atomic(tmp_path, "x")
    with pytest.raises(OutputFileError, match="does not exist"):
        write_text_atomic(tmp_path / "missing" / "a.csv", "x")


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib import cbook
    import matplotlib.pyplot as plt
    from trusbot.report.figures import save

    def slow_png(self, filename_or_obj, **kwargs):
        # The drawing is under way: half a PNG is out, then the process is killed.
        with cbook.open_file_cm(filename_or_obj, "wb") as fh:
            fh.write(b"\\x89PNG half")
            fh.flush()
            print("writing", flush=True)
            time.sleep(60)

    FigureCanvasAgg.print_png = slow_png
    fig = plt.figure()
    fig.gca().plot([0, 1])
    save(fig, sys.argv[1])
""")


def test_sigkill_while_drawing_a_figure_keeps_the_old_figure(tmp_path):
    path = tmp_path / "workspace.png"
    old = b"\x89PNG the old, complete figure"
    path.write_bytes(old)
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "writing"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert path.read_bytes() == old
    leftovers = [p.name for p in tmp_path.iterdir() if p != path]
    assert all(n.startswith(".workspace.png.") and n.endswith(".tmp") for n in leftovers)


_TERMINATED_CLI = textwrap.dedent("""
    import sys, time
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib import cbook
    from trusbot.cli import main

    def slow_png(self, filename_or_obj, **kwargs):
        with cbook.open_file_cm(filename_or_obj, "wb") as fh:
            fh.write(b"\\x89PNG half")
            fh.flush()
            print("writing", flush=True)
            time.sleep(60)

    FigureCanvasAgg.print_png = slow_png
    sys.exit(main(["informative", "--figure", sys.argv[1]]))
""")


def test_sigterm_during_a_figure_write_cleans_up(tmp_path):
    path = tmp_path / "fig12.png"
    old = b"\x89PNG the old figure"
    path.write_bytes(old)
    proc = subprocess.Popen([sys.executable, "-c", _TERMINATED_CLI, str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "writing"
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig12.png"]
