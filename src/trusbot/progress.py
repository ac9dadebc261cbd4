"""How trusbot reports progress: ``progress(done, total)``; solvers add scipy's ``callback``.

Two callbacks, one for each purpose:

- **progress(done, total)** — every long-running library function (a calibration step, a
  protocol on the twin, a collection from a real robot, the demo) takes ``progress``, a
  :class:`Progress`: called with the units of work finished so far and the expected total,
  both ints, whenever ``done`` grows (the demo calls it with 0 as it starts). Where the work
  may end early the total is its cap (a solver's iteration limit), so the last call can have
  ``done < total``. It is for display (the CLI's bars); raising from it (e.g.
  ``KeyboardInterrupt``) stops the work.

  Units and totals: ``calibrate_stage``/``calibrate_assembly``, a PSO iteration (InfoPSO:
  a step) of at most ``max_iter`` (``max_sweeps`` × groups); ``run_stage_protocol``/
  ``run_assembly_protocol`` and ``collect_stage``/``collect_assembly``, a pose of the
  protocol's (a resumed collection counts the file's poses as done); ``run_demo``, a step of
  ``DEMO_STEPS``.

- **callback(intermediate_result)** — the solvers :func:`~trusbot.calibration.pso` and
  :func:`~trusbot.calibration.infopso` take scipy's ``callback``: called after each PSO
  iteration (each InfoPSO step) with a result object of the type the solver returns, its
  fields as they stand then (``x``, ``fun``, ``nfev``, ``nit``, the history so far;
  ``success`` False and ``message`` saying where it is).

Examples
--------
>>> seen = []
>>> def progress(done: int, total: int) -> None:
...     seen.append((done, total))
>>> isinstance(progress, Progress)
True
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

__all__ = ["Progress"]


@runtime_checkable
class Progress(Protocol):
    """``progress(done, total)``: units of work finished and expected, for display."""

    def __call__(self, done: int, total: int, /) -> None: ...
