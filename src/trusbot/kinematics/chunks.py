"""Evaluate an element-wise kernel over cache-sized chunks, on a small thread pool.

The stage kinematics are a few dozen arithmetic passes over the points. Done over a
whole array of 10⁶ points each pass streams 8 MB through memory; done over chunks of
:data:`CHUNK_POINTS` points the temporaries stay in the L2 cache and are reused, and
the chunks run on ``min(2, cpu count)`` threads (numpy releases the GIL inside its
loops). Measured in ``bench/kinematics.py`` (see bench/RESULTS.md): the chunking alone is
worth 2–3× on FK and IK (the temporaries stay in cache); the second thread pays only when the
second core is free — on this shared machine it ranged from 0.8× to 1.5× of one thread between
runs, so ``TRUSBOT_THREADS=1`` is the setting for a busy machine. Chunking also bounds the
memory: the temporaries of the chunks in flight, not of the whole input.

Inputs of at most :data:`CHUNK_POINTS` rows run in one piece, inputs below
:data:`THREAD_MIN_POINTS` rows chunk by chunk in the calling thread; set
``TRUSBOT_THREADS=1`` to never use a thread.
"""

from __future__ import annotations

import os
import threading
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from concurrent.futures import ThreadPoolExecutor

__all__ = ["CHUNK_POINTS", "THREAD_MIN_POINTS", "map_chunks", "n_threads"]

CHUNK_POINTS = 16384
THREAD_MIN_POINTS = 65536

_pools: dict[int, ThreadPoolExecutor] = {}
_pool_lock = threading.Lock()


_CPUS = os.cpu_count() or 1


def n_threads() -> int:
    """Worker threads used for large inputs: ``TRUSBOT_THREADS`` or min(2, cpu count).

    Returns
    -------
    int
        ``TRUSBOT_THREADS`` when it is a whole number ≥ 1 (any size, not capped at the cpu
        count), else min(2, cpu count); read from the environment on every call.
    """
    env = os.environ.get("TRUSBOT_THREADS", "")
    if env.strip().isdigit() and int(env) >= 1:
        return int(env)
    return max(1, min(2, _CPUS))


def _executor(workers: int) -> ThreadPoolExecutor:
    from concurrent.futures import ThreadPoolExecutor  # only when a large input needs threads

    with _pool_lock:
        if workers not in _pools:
            _pools[workers] = ThreadPoolExecutor(max_workers=workers,
                                                 thread_name_prefix="trusbot-chunk")
        return _pools[workers]


def map_chunks(kernel: Callable[..., None], n: int, inputs: tuple[np.ndarray, ...],
               outputs: tuple[np.ndarray, ...], *, chunk: int | None = None,
               threads: int | None = None) -> None:
    """Call ``kernel(*input_chunks, *output_chunks)`` over row ranges covering ``n`` rows.

    Parameters
    ----------
    kernel : callable
        Writes its results into the output chunks it is given (views, in place).
    n : int
        Number of rows (the first axis of every input and output).
    inputs, outputs : tuple of ndarray
        Arrays with ``n`` rows; each chunk is a contiguous row range of each.
    chunk : int, optional
        Rows per chunk; default :data:`CHUNK_POINTS`.
    threads : int, optional
        Worker threads; default :func:`n_threads`. Inputs below
        :data:`THREAD_MIN_POINTS` rows always run inline.
    """
    chunk = CHUNK_POINTS if chunk is None else max(1, int(chunk))
    if n <= chunk:  # one piece: no thread, no slicing
        kernel(*inputs, *outputs)
        return
    workers = n_threads() if threads is None else max(1, int(threads))
    starts = range(0, n, chunk)

    def run(start: int) -> None:
        stop = min(start + chunk, n)
        kernel(*(a[start:stop] for a in inputs), *(a[start:stop] for a in outputs))

    if workers == 1 or n < THREAD_MIN_POINTS:
        for s in starts:
            run(s)
        return
    # list() re-raises the first exception of any chunk in this thread
    list(_executor(workers).map(run, starts))
