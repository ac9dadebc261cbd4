"""One progress signature (trusbot.progress): progress(done, total); solvers: callback(result)."""

import io
import sys

import numpy as np

from trusbot.calibration import (CalibrationOptions, InfoPSOOptions, InfoPSOResult, PSOOptions, PSOResult,
                                 calibrate_assembly, calibrate_stage, infopso, pso)
from trusbot import StageGeometry
from trusbot.cli._common import Progress as Bar
from trusbot.progress import Progress
from trusbot.protocols import assembly_protocol, single_stage_protocol
from trusbot.twin import VirtualRobot, run_assembly_protocol, run_stage_protocol


def _sphere(X):
    return np.sum((X - 0.3) ** 2, axis=1)


BOX = (np.full(3, -1.0), np.full(3, 1.0))


def test_pso_callback_gets_the_run_so_far_as_a_pso_result():
    seen = []
    res = pso(_sphere, BOX, options=PSOOptions(n_particles=8, max_iter=40), rng=1, callback=seen.append)
    assert all(type(r) is PSOResult for r in seen)
    assert [r.nit for r in seen] == list(range(1, res.nit + 1))
    assert [r.nfev for r in seen] == [8 * (k + 1) for k in range(1, res.nit + 1)]
    assert all(len(r.history) == r.nit + 1 and not r.success for r in seen)
    last = seen[-1]
    np.testing.assert_array_equal(last.x, res.x)
    assert last.fun == res.fun and np.array_equal(last.history, res.history)
    assert seen[0].x is not seen[1].x  # a copy: the swarm's later moves do not change it


def test_infopso_callback_gets_the_run_so_far_after_each_step():
    seen = []
    res = infopso(_sphere, [[0], [1, 2]], BOX, np.ones(3), rng=2, callback=seen.append,
                  options=InfoPSOOptions(pso=PSOOptions(n_particles=8, max_iter=30), max_sweeps=3))
    assert all(type(r) is InfoPSOResult for r in seen)
    assert [len(r.steps) for r in seen] == list(range(1, len(res.steps) + 1))
    assert [r.nit for r in seen] == [1 + k // 2 for k in range(len(res.steps))]
    assert seen[0].message == "sweep 1, group 1 of 2" and seen[1].message == "sweep 1, group 2 of 2"
    np.testing.assert_array_equal(seen[-1].x, res.x)
    assert seen[-1].fun == res.fun and seen[-1].nfev == res.nfev


def _recorder():
    calls = []

    def progress(done: int, total: int) -> None:
        calls.append((done, total))
    return progress, calls


def test_calibration_reports_done_and_its_cap(ideal):
    options = CalibrationOptions(pso=PSOOptions(n_particles=10, max_iter=25),
                                 infopso=InfoPSOOptions(pso=PSOOptions(n_particles=8, max_iter=20), max_sweeps=3))
    progress, calls = _recorder()
    res = calibrate_stage(ideal.top, "pso", options=options, progress=progress)
    assert calls == [(k, 25) for k in range(1, res.nit + 1)]
    progress, calls = _recorder()
    res = calibrate_stage(ideal.top, "infopso", options=options, progress=progress)
    from trusbot.calibration.calibrate import _infopso_groups
    groups = len(_infopso_groups(StageGeometry()))
    assert calls == [(k, 3 * groups) for k in range(1, len(calls) + 1)]
    assert res.nit == -(-len(calls) // groups)  # the sweeps the steps make up
    progress, calls = _recorder()
    from trusbot.calibration import calibration_from_results
    stages = calibration_from_results(calibrate_stage(ideal.top, "map"), calibrate_stage(ideal.bottom, "map"))
    res = calibrate_assembly(ideal.assembly, stages, "pso", options=options, progress=progress)
    assert calls == [(k, 25) for k in range(1, res.nit + 1)]


def test_protocols_on_the_twin_report_each_pose():
    robot = VirtualRobot(scenario="ideal", rng=1)
    protocol = single_stage_protocol()
    progress, calls = _recorder()
    run_stage_protocol(robot, "top", protocol, progress=progress)
    assert calls == [(k, len(protocol)) for k in range(1, len(protocol) + 1)]
    pairs = assembly_protocol()
    progress, calls = _recorder()
    run_assembly_protocol(robot, pairs, progress=progress)
    assert calls == [(k, len(pairs)) for k in range(1, len(pairs) + 1)]


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_the_cli_bar_is_a_progress_and_follows_done_and_total(monkeypatch):
    monkeypatch.setattr(sys, "stderr", _Terminal())
    bar = Bar(True, "pso")
    assert isinstance(bar, Progress)
    bar(3, 40)
    bar(7, 40)
    assert (bar.bar.n, bar.bar.total) == (7, 40)
    bar.close()
    assert "pso" in sys.stderr.getvalue()
    quiet = Bar(False, "pso")
    quiet(1, 2)  # disabled (--json): nothing drawn, nothing raised
    assert quiet.bar is None
