"""How trusbot takes randomness: one argument, ``rng``, as in scipy (≥ 1.15, SPEC 7).

Every public function or class that draws random numbers takes ``rng``: an ``int`` seed, a
:class:`numpy.random.Generator`, or ``None`` (fresh entropy from the operating system). The
CLI's ``--seed N`` is passed as ``rng=N``. There are two kinds of user:

- **One stream** (the solvers :func:`~trusbot.calibration.pso`,
  :func:`~trusbot.calibration.infopso`, the calibration steps): ``rng`` goes through
  :func:`numpy.random.default_rng`, so ``rng=5`` and ``rng=np.random.default_rng(5)`` give the
  same result, and a Generator passed in is advanced (two calls with one Generator differ).
- **Several independent streams** (the twin: pose scatter, tracker noise and power-up pose of a
  :class:`~trusbot.twin.VirtualRobot`; the demo; a coverage trial): each is seeded from one
  integer, ``default_rng([seed, k])`` with its own ``k`` (or a seed derived from it, such as
  ``seed + 1`` for a second calibration), so that for one seed the streams are independent
  (distinct seed sequences) and each stays the same when another is drawn from more or less.
  Given a Generator, such a function first draws its integer seed from it (:func:`seed_from`:
  one draw), then proceeds as for that seed, which it records where it records one (the demo's
  report). So ``VirtualRobot(rng=g)`` for a fresh
  ``g = np.random.default_rng(5)`` is ``VirtualRobot(rng=seed_from(np.random.default_rng(5)))``,
  not ``VirtualRobot(rng=5)``.

Defaults are deterministic (``rng=0``) where results are meant to be reproducible without
asking (the twin, the calibration steps, the demo), and ``None`` for the bare solvers, as scipy.

Examples
--------
>>> import numpy as np
>>> as_generator(3).random() == np.random.default_rng(3).random()
True
>>> seed_from(7)
7
>>> seed_from(np.random.default_rng(7)) == seed_from(np.random.default_rng(7))
True
"""

from __future__ import annotations

import numbers
from typing import TypeAlias

import numpy as np

from .errors import ConfigError

__all__ = ["RNGLike", "as_generator", "seed_from"]

#: What an ``rng`` argument accepts: an int seed (≥ 0), a Generator, or None (fresh entropy).
RNGLike: TypeAlias = int | np.integer | np.random.Generator | None


def _check(rng: object) -> None:
    if isinstance(rng, bool) or not (rng is None or isinstance(rng, (numbers.Integral, np.random.Generator))):
        raise ConfigError(f"rng must be an int seed, a numpy.random.Generator or None, not {rng!r}")
    if isinstance(rng, numbers.Integral) and int(rng) < 0:
        raise ConfigError(f"rng = {int(rng)}: a seed must be >= 0")


def as_generator(rng: RNGLike) -> np.random.Generator:
    """The Generator of a one-stream user: ``numpy.random.default_rng(rng)``.

    A Generator is returned as it is (not copied), so drawing from the result advances it.

    Raises
    ------
    ConfigError
        If ``rng`` is not an int ≥ 0, a Generator or None.
    """
    _check(rng)
    return np.random.default_rng(rng)


def seed_from(rng: RNGLike) -> int:
    """The integer seed a several-stream user derives its streams from.

    An int is its own seed; a Generator gives one draw in [0, 2**63); None a seed from fresh
    entropy.

    Raises
    ------
    ConfigError
        If ``rng`` is not an int ≥ 0, a Generator or None.
    """
    _check(rng)
    if isinstance(rng, numbers.Integral):
        return int(rng)
    return int(np.random.default_rng(rng).integers(2**63))
