"""A fuzz test of the whole CLI: a generated table of bad inputs for every command's inputs.

Each command is given as a template with good inputs; every case replaces one input (a
file, a number, an output path) with a bad one. For every case the invariants of
DESIGN.md §8–§9 must hold:

- no traceback and no "internal error" on stderr, and the exit code is not 1;
- a command that fails (exit code other than 0) changed and created no file;
- a command never changes one of its input files, whatever its exit code.

Runs in-process (``main(argv)``), in a folder of its own, bounded to a few seconds.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from pathlib import Path

import pytest

from trusbot.cli import main
from trusbot.io import write_calibration, write_table
from trusbot.params import Calibration

# --------------------------------------------------------------------------- bad inputs
_STAGE = "theta1_rad,theta2_rad,x_mm,y_mm\n"


def _rows(n: int = 12) -> str:
    return "".join(f"{0.5 * i},{0.5 * i + 0.7},{5 + i}.5,-{i}.25\n" for i in range(n))


BAD_CSV: dict[str, bytes] = {
    "empty": b"",
    "header only": _STAGE.encode(),
    "binary": bytes(range(256)) * 8,
    "latin-1": (_STAGE + _rows() + "0.1,0.8,1,2 # caf\xe9\n").encode("latin-1"),
    "field of 140 KiB": (_STAGE + "0,0.7," + "1" * 140_000 + ",1\n" + _rows()).encode(),
    "400-digit number": (_STAGE + _rows() + "0,0.7," + "9" * 400 + ",1\n").encode(),
    "nan": (_STAGE + _rows() + "0,0.7,nan,1\n").encode(),
    "-inf": (_STAGE + _rows() + "0,0.7,-inf,1\n").encode(),
    "1e308": (_STAGE + _rows() + "0,0.7,1e308,1\n").encode(),
    "text in a number": (_STAGE + _rows() + "0,0.7,abc,1\n").encode(),
    "missing column": b"theta1_rad,x_mm\n1,2\n",
    "ragged row": (_STAGE + _rows() + "0,0.7,1\n").encode(),
    "degrees": (_STAGE + "".join(f"{10 * i},{10 * i + 40},1,2\n" for i in range(12))).encode(),
    "unclosed quote": (_STAGE + _rows() + '"0,0.7,1,2\n').encode(),
    "NUL byte": (_STAGE + _rows() + "0,0.7,1\x00,2\n").encode(),
    "blank lines only": b"\n\n\n",
    "duplicate column": b"theta1_rad,theta1_rad,theta2_rad,x_mm,y_mm\n1,1,1.7,1,1\n",
    "delta out of limits": (_STAGE + "".join(f"{0.1 * i},{0.1 * i - 0.5},1,1\n"
                                            for i in range(12))).encode(),
}

_CAL = '{"schema": "trusbot/calibration-1", '
BAD_JSON: dict[str, bytes] = {
    "empty": b"",
    "not JSON": b"schema = trusbot\n",
    "latin-1": (_CAL + '"note": "caf\xe9"}').encode("latin-1"),
    "100,000 deep": b"[" * 100_000 + b"]" * 100_000,
    "deep in meta": (_CAL + '"meta": ' + "[" * 70 + "]" * 70 + "}").encode(),
    "400-digit integer": (_CAL + '"assembly": {"dx_t": ' + "1" * 400 + "}}").encode(),
    "5000-digit integer": (_CAL + '"assembly": {"dx_t": ' + "1" * 5000 + "}}").encode(),
    "1e400": (_CAL + '"assembly": {"dx_t": 1e400}}').encode(),
    "NaN": (_CAL + '"assembly": {"dx_t": NaN}}').encode(),
    "repeated key": (_CAL + '"assembly": {"dx_t": 1, "dx_t": 2}}').encode(),
    "array": b"[1, 2, 3]",
    "other schema": b'{"schema": "trusbot/calibration-0"}',
    "string value": (_CAL + '"stages": {"top": {"dr": "1"}}}').encode(),
    "unknown stage": (_CAL + '"stages": {"middle": {}}}').encode(),
    "stages a list": (_CAL + '"stages": [1]}').encode(),
    # Physically absurd values (``"dr": 1e300``) are issue 10 item 6, plausibility of contents.
}

BAD_TOML: dict[str, bytes] = {
    "not TOML": b"[top\nr_mm = 3\n",
    "latin-1": "[top]\n# caf\xe9\nr_mm = 18.0\n".encode("latin-1"),
    "400-digit integer": b"[top]\nr_mm = " + b"1" * 400 + b"\n",
    "5000-digit integer": b"[top]\nr_mm = " + b"1" * 5000 + b"\n",
    "deep array": b"x = " + b"[" * 100_000 + b"]" * 100_000 + b"\n",
    "unknown section": b"[middle]\nr_mm = 1\n",
    "string value": b'[top]\nr_mm = "18"\n',
    "negative length": b"[top]\nr_mm = -5.0\n",
    "inf": b"[top]\nd1_mm = inf\n",
    "empty limits": b"[top]\ndelta_min_deg = 50\ndelta_max_deg = 30\n",
    "binary": bytes(range(256)),
}

BAD_PATHS = {"missing": "missing.file", "folder": "sub", "dev-zero": "/dev/zero",
             "fifo": "fifo", "empty name": ""}
BAD_OUTPUTS = {"missing folder": "nowhere/out.x", "a folder": "sub", "a device": "/dev/null",
               "a fifo": "fifo", "unwritable folder": "/proc/trusbot-out.x", "empty name": ""}
BAD_FIGURES = {"missing folder": "nowhere/figure.png", "a folder": "sub.png",
               "a device": "/dev/null", "unwritable folder": "/proc/trusbot-figure.png",
               "empty name": "", "bad extension": "figure.xyz", "no extension": "figure",
               "latex format": "figure.pgf"}
BAD_FLOATS = ["nan", "inf", "-inf", "1e308", "-1e308", "1" * 400, "abc", ""]
BAD_INTS = ["-1", "0", "10000000", "1" * 400, "1.5", "abc"]
BAD_SEEDS = ["-1", "1" * 400, "4294967296", "1.5", "abc"]
BAD_PORTS = ["70000", "-1", "65536", "abc"]

# --------------------------------------------------------------------------- commands
# {name} placeholders are good inputs; each is replaced in turn by the bad values of its kind.
KINDS = {"stage": "csv", "joints": "csv", "points": "csv", "assembly": "csv", "fiducials": "csv",
         "probe": "csv", "needle": "csv",
         "reg": "json", "cal": "json",
         "toml": "toml", "out": "out", "fig": "fig", "dir": "out", "float": "float",
         "int": "int", "seed": "seed", "port": "port"}
TEMPLATES = [
    "fk --stage top --in {joints} --params {cal} --config {toml}",
    "ik --stage bottom --in {points} --params {cal} --config {toml}",
    "plan --target {float} 2 -190 --params {cal} --config {toml}",
    "plan --sagittal 45 {float} --probe-rotation-deg {float} --probe-translation-mm 40",
    "plan --target 0 0 -190 --direction 0 {float} -1",
    "workspace --figure {fig} --config {toml}",
    "informative --figure {fig} --config {toml}",
    "simulate stage --out {out} --poses {joints} --truth {cal} --seed {seed} --noise-mm {float} "
    "--config {toml}",
    "simulate stage --out {out} --poses {points} --stage bottom",
    "simulate assembly --out {out} --params {cal} --truth {cal} --seed {seed} --noise-mm {float}",
    "design-poses --stage top --n {int} --out {out}",
    "design-poses --stage top --n 8 --sigma-mm {float} --joint-sigma-rad {float} "
    "--approach-deg {float} --config {toml}",
    "design-poses --stage top --evaluate {joints}",
    "calibrate stage {stage} --stage top --method lm --params {cal} --out {out} --seed {seed} "
    "--log-file {out} --config {toml}",
    "calibrate assembly {assembly} --params {cal} --method map --out {out}",
    "verify {assembly} --params {cal} --figure {fig} --config {toml}",
    "serve --port {port} --params {cal} --speed {float} --heartbeat-s {float} --seed {seed} "
    "--config {toml}",
    "demo --out {dir} --seed {seed} --config {toml} --quick",
    "collect stage --stage top --protocol {joints} --out {out} --params {cal} --seed {seed} "
    "--settle-s {float} --config {toml}",
    "collect stage --stage bottom --protocol {points} --out {out} --samples {int} --retries {int} "
    "--max-scatter-mm {float}",
    "collect assembly --out {out} --params {cal} --seed {seed} --log-file {out}",
    "sim --truth {cal} --seed {seed} --ads-port {port} --igtl-port {port} --noise-mm {float} "
    "--speed {float} --rate-hz {float} --watchdog-s {float} --config {toml}",
    "view --joints 0.1 0.8 0.1 0.8 0.1 0.8 0 {float} --out {fig} --params {cal} --config {toml}",
    "view --plan-json {cal} --out {fig}",
    "register {fiducials} --out {out} --json",
    "plan --image 1 2 -50 --registration {reg} --params {cal} --json",
    "simulate probe --out {out} --truth {cal} --seed {seed} --sigma-mm {float} --marker-mm {float} 0 40",
    "simulate needle --out {out} --params {cal} --truth {cal} --seed {seed}",
    "calibrate probe {probe} --params {cal} --method map --out {out} --marker-mm 25 {float} 40",
    "calibrate needle {needle} --params {cal} --method lm --out {out} --config {toml}",
]
# An output that is one of the command's inputs, through its own name or a link.
CLASHES = [
    "calibrate stage stage.csv --stage top --method lm --out {same}",
    "calibrate assembly assembly.csv --params cal.json --method lm --out {same}",
    "simulate stage --truth cal.json --out {same}",
    "simulate stage --poses joints.csv --out {same}",
    "simulate assembly --params cal.json --out {same}",
    "design-poses --stage top --n 8 --config geometry.toml --out {same}",
    "verify assembly.csv --params cal.json --figure {same}",
    "workspace --config geometry.toml --figure {same}",
    "calibrate stage stage.csv --stage top --method lm --log-file {same}",
    "collect stage --stage top --protocol joints.csv --params cal.json --out {same}",
    "collect stage --stage top --protocol joints.csv --out {same} --resume",
    "view --joints 0.1 0.8 0.1 0.8 0.1 0.8 0 0 --params cal.json --out {same}",
    "calibrate probe probe.csv --params cal.json --out {same}",
    "calibrate needle needle.csv --params cal.json --out {same}",
    "simulate needle --params cal.json --out {same}",
]


def _good_files(folder: Path) -> dict[str, str]:
    import numpy as np

    from trusbot.twin import run_assembly_protocol, run_stage_protocol, VirtualRobot
    from trusbot.protocols import StageProtocol, assembly_protocol
    robot = VirtualRobot(rng=5)
    robot.home()
    th1 = np.linspace(-2.5, 2.5, 14)
    joints = np.column_stack([th1, th1 + np.radians(np.linspace(32, 48, 14))])
    write_table(folder / "joints.csv", {"theta1_rad": joints[:, 0], "theta2_rad": joints[:, 1]})
    write_table(folder / "points.csv", {"x_mm": np.linspace(-20, 20, 9), "y_mm": np.linspace(5, -5, 9)})
    from trusbot.kinematics import stage_fk
    data = run_stage_protocol(robot, "top", StageProtocol(stage_fk(joints), {"pose": np.arange(14)},
                                                          joints=joints))
    write_table(folder / "stage.csv", data.columns())
    full = assembly_protocol()
    few = type(full)(full.top_points[::10], full.bottom_points[::10],
                     {k: np.asarray(v)[::10] for k, v in full.labels.items()})
    write_table(folder / "assembly.csv", run_assembly_protocol(robot, few).columns())
    write_calibration(folder / "cal.json", Calibration.paper_table5())
    from trusbot.protocols import needle_protocol, probe_protocol
    from trusbot.twin import run_needle_protocol, run_probe_protocol
    write_table(folder / "probe.csv", run_probe_protocol(robot, probe_protocol(rotations=3, translations=3,
                                                                               repetitions=1)).columns())
    write_table(folder / "needle.csv", run_needle_protocol(robot, needle_protocol(poses=2, depths=2,
                                                                                  rotations=2)).columns())
    image = np.random.default_rng(0).uniform(-20, 20, (8, 3))
    base = image + [0.0, -45.0, -150.0]
    write_table(folder / "fiducials.csv", {**{f"image_{a}_mm": image[:, i] for i, a in enumerate("xyz")},
                                           **{f"base_{a}_mm": base[:, i] for i, a in enumerate("xyz")}})
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["register", str(folder / "fiducials.csv"), "--out", str(folder / "reg.json")]) == 0
    (folder / "geometry.toml").write_text("[planning]\nmax_tilt_deg = 25.0\n")
    (folder / "sub").mkdir()
    (folder / "sub.png").mkdir()
    os.mkfifo(folder / "fifo")
    return {"stage": "stage.csv", "joints": "joints.csv", "points": "points.csv",
            "assembly": "assembly.csv", "fiducials": "fiducials.csv", "reg": "reg.json",
            "probe": "probe.csv", "needle": "needle.csv",
            "cal": "cal.json", "toml": "geometry.toml",
            "out": "out.x", "fig": "figure.png", "dir": "report", "float": "1.5", "int": "8",
            "seed": "3", "port": "0"}


def _cases(good: dict[str, str]) -> list[tuple[str, list[str], dict[str, bytes]]]:
    """(description, argv, files to write first) for every template, slot and bad value."""
    cases = []
    bad_files = {"csv": BAD_CSV, "json": BAD_JSON, "toml": BAD_TOML}
    for template in TEMPLATES:
        words = template.split()
        slots = sorted({w for w in words if w.startswith("{")})
        for slot in slots:
            name = slot.strip("{}")
            kind = KINDS[name]
            if kind in bad_files:
                bads = {f"{kind} {k}": (f"bad.{kind}", {f"bad.{kind}": v})
                        for k, v in bad_files[kind].items()}
                bads.update({f"path {k}": (v, {}) for k, v in BAD_PATHS.items()})
            elif kind in ("out", "fig"):
                table = BAD_FIGURES if kind == "fig" else BAD_OUTPUTS
                if name == "dir":
                    table = {"a file": "cal.json", "an old report": "oldreport", "a device": "/dev/null",
                             "unwritable": "/proc/trusbot-report"}
                bads = {f"output {k}": (v, {}) for k, v in table.items()}
            else:
                values = {"float": BAD_FLOATS, "int": BAD_INTS, "seed": BAD_SEEDS,
                          "port": BAD_PORTS}[kind]
                bads = {f"{kind} {v[:12]!r}": (v, {}) for v in values}
            for label, (value, files) in bads.items():
                argv = []
                for w in words:
                    if w == slot:
                        argv.append(value)
                    elif w.startswith("{"):
                        argv.append(good[w.strip("{}")])
                    else:
                        argv.append(w)
                cases.append((f"{template.split(' --')[0]} | {name} = {label}", argv, files))
    for template in CLASHES:
        words = template.split()
        inputs = [w for w in words if w.endswith((".csv", ".json", ".toml"))]
        for target in inputs:
            for via in ("name", "link"):
                value = target if via == "name" else f"link-to-{target}"
                argv = [value if w == "{same}" else w for w in words]
                cases.append((f"{' '.join(words[:2])} | output = input {target} by {via}", argv, {}))
    return cases


def _snapshot(folder: Path) -> dict[str, tuple]:
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            st = os.lstat(p)
            digest = hashlib.sha1(p.read_bytes()).hexdigest() if p.is_file() and not p.is_symlink() \
                and not p.is_fifo() else ""
            out[str(p.relative_to(folder))] = (st.st_mode, st.st_size, st.st_mtime_ns, digest)
    return out


def test_cli_fuzz_no_traceback_no_exit_1_no_changed_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    good = _good_files(tmp_path)
    for name in ("stage.csv", "joints.csv", "cal.json", "geometry.toml", "assembly.csv"):
        os.symlink(name, tmp_path / f"link-to-{name}")
    (tmp_path / "oldreport").mkdir()
    (tmp_path / "oldreport" / "report.html").write_text("an earlier report")
    import trusbot.igtl.server as server
    import trusbot.sim as sim
    from trusbot.errors import TrusbotError
    monkeypatch.setattr(server.BRPServer, "serve_forever", lambda self: self.request_stop())

    def no_sim(*_, **__):  # a sim that would start serves until stopped: refuse instead
        raise TrusbotError("the sim would have started")
    monkeypatch.setattr(sim, "SimServer", no_sim)
    cases = _cases(good)
    assert len(cases) > 400
    inputs = {p: (tmp_path / p).read_bytes() for p in good.values() if (tmp_path / p).is_file()}
    failures = []
    for description, argv, files in cases:
        for name, data in files.items():
            (tmp_path / name).write_bytes(data)
        before = _snapshot(tmp_path)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        stderr = err.getvalue()
        after = _snapshot(tmp_path)
        problems = []
        if "Traceback" in stderr or "internal error" in stderr:
            problems.append("traceback/internal error")
        if code == 1:
            problems.append("exit 1")
        if code != 0 and after != before:
            changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
            problems.append(f"failed but changed {changed}")
        for name, data in inputs.items():
            if (tmp_path / name).read_bytes() != data:
                problems.append(f"input {name} changed")
                (tmp_path / name).write_bytes(data)
        if problems:
            failures.append(f"{description}: argv {argv} -> exit {code}: {'; '.join(problems)}; "
                            f"stderr {stderr.strip()[-300:]!r}")
        for name in set(after) - set(before):  # outputs of a command that succeeded
            p = tmp_path / name
            if p.is_file() or p.is_symlink():
                p.unlink()
            elif p.is_dir():
                import shutil
                shutil.rmtree(p)
        for name in files:
            (tmp_path / name).unlink()
    assert not failures, f"{len(failures)} of {len(cases)} cases broke an invariant:\n" + "\n".join(failures)


# ------------------------------------------------- every numeric flag of every command
#: Numbers a typed flag must refuse with exit 2 whatever the flag: too large for any bound, not
#: finite, Python-only spellings (``1_000``, which ``float`` and ``int`` take), nothing at all.
BAD_NUMBERS = ["1e308", "-1e308", "1_000", "nan", "inf", "-inf", "", "1" * 400, " 1"]


def _numeric_flags():
    import argparse

    from trusbot import cli
    from trusbot.cli._files import file_role

    from cli_parsers import leaf_parsers
    parser = cli._parser()
    for path, leaf in leaf_parsers(parser):
        for action in leaf._actions:
            if action.option_strings and action.type is not None and file_role(action) is None \
                    and not isinstance(action, argparse._HelpAction):
                yield parser, path, leaf, action


def test_every_numeric_flag_refuses_bad_numbers_with_exit_2(tmp_path, monkeypatch):
    from trusbot import cli

    from cli_parsers import required_argv
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in.csv").write_text("x\n")
    flags = list(_numeric_flags())
    assert len(flags) >= 40  # --seed, --speed, --target, ... of every command
    monkeypatch.setattr(cli, "_parser", lambda: flags[0][0])
    import trusbot.igtl.server as server
    import trusbot.sim as sim
    monkeypatch.setattr(server.BRPServer, "start", lambda self: pytest.fail("serve would listen"))
    monkeypatch.setattr(sim, "SimServer", lambda *_, **__: pytest.fail("sim would listen"))
    failures = []
    for _, path, leaf, action in flags:
        n = action.nargs if isinstance(action.nargs, int) else 1
        for bad in BAD_NUMBERS:
            values = [bad] + ["0"] * (n - 1)
            words = [f"{action.option_strings[0]}={bad}"] if n == 1 else [action.option_strings[0], *values]
            if action.nargs == "+":  # view --joints: the bad value among eight good ones
                words = [action.option_strings[0], *(["0"] * 7), bad]
            argv = [*path, *words, *required_argv(leaf, {action.dest}, {"out": "out.x", "other": "in.csv"})]
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(argv)
            if code != 2 or "Traceback" in err.getvalue():
                failures.append(f"{argv}: exit {code}: {err.getvalue().strip()[-200:]!r}")
    assert not failures, "\n".join(failures)
    assert sorted(os.listdir(tmp_path)) == ["in.csv"]  # nothing written


def test_minus_zero_is_zero_for_every_numeric_flag():
    import argparse
    for _, path, _, action in _numeric_flags():
        try:
            value = action.type("-0")
        except argparse.ArgumentTypeError:
            continue  # a flag whose range excludes 0 (--speed): refused, with its range
        assert value == 0 and str(value) in ("0", "0.0"), (path, action.option_strings, value)
