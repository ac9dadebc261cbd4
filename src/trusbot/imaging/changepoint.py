"""Where a bright run along a line starts and ends: the change-point of a shift in mean.

A profile ``z`` in units of the background's standard deviation (0 in tissue) is, along a
needle's shaft, shifted up by the shaft's contrast ``μ``. The log-likelihood ratio of
"shaft" against "tissue" for one sample is ``μ z − μ²/2``; the run of samples that
maximises its sum is the maximum-likelihood shaft, its ends the change-points. Its
uncertainty is that of the argmax of a two-sided random walk with drift (Yao 1987): for
independent unit-variance samples and a shift δ the change-point's error has a standard
deviation of √26 / δ² samples; correlated samples (integrated correlation time τ, samples)
stretch it to √26 τ / δ² (:func:`changepoint_sd`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["max_sum_run", "changepoint_sd", "integrated_correlation", "YAO_SD"]

#: Standard deviation of the argmax of B(s) − |s|/2 for a two-sided Brownian motion B (its variance is 26).
YAO_SD = math.sqrt(26.0)


def max_sum_run(gain: np.ndarray) -> tuple[int, int, float]:
    """The run of consecutive samples with the largest sum (Kadane's problem), vectorised.

    Parameters
    ----------
    gain : ndarray, shape (n,)
        Per-sample gain (e.g. the log-likelihood ratio), n ≥ 1.

    Returns
    -------
    first, last : int
        Indices of the run's first and last sample (inclusive).
    total : float
        Its sum (the largest single sample if every gain is negative).
    """
    g = np.asarray(gain, float)
    c = np.concatenate([[0.0], np.cumsum(g)])  # c[j] = sum of g[:j]
    low = np.minimum.accumulate(c[:-1])  # smallest prefix before each end
    best = c[1:] - low
    last = int(np.argmax(best))
    first = int(np.argmin(c[: last + 1]))  # where that smallest prefix is
    return first, last, float(best[last])


def integrated_correlation(noise: np.ndarray, max_lag: int) -> float:
    """Integrated correlation time 1 + 2 Σ ρ(k) of stationary rows, samples.

    Parameters
    ----------
    noise : ndarray, shape (m, n)
        m independent rows of zero-mean noise sampled at one step (e.g. background lines).
    max_lag : int
        Sum the autocorrelation up to this lag, or to its first non-positive value.

    Returns
    -------
    float
        τ ≥ 1: the number of samples that carry as much as one independent sample.
    """
    x = np.atleast_2d(np.asarray(noise, float))
    x = x - x.mean(axis=1, keepdims=True)
    var = float(np.mean(x * x))
    if not var > 0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, x.shape[1] - 2) + 1):
        rho = float(np.mean(x[:, k:] * x[:, :-k])) / var
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


def changepoint_sd(shift: float, tau: float) -> float:
    """Standard deviation of the maximum-likelihood change-point of a mean shift, samples.

    Parameters
    ----------
    shift : float
        The shift δ in units of the samples' standard deviation (> 0).
    tau : float
        Integrated correlation time of the samples (1 if independent), samples.

    Returns
    -------
    float
        √26 τ / δ² (Yao 1987), samples.
    """
    return YAO_SD * tau / max(shift, 1e-6) ** 2
