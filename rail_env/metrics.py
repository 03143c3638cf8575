"""Response metrics of recorded signals: settling time, peaks, confidence intervals."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats


def settling_time(
    t: ArrayLike, signal: ArrayLike, final: float, band: float = 0.02, start: float = 0.0
) -> float:
    """Time after ``start`` from which ``signal`` stays within ``band`` of ``final``.

    The band is relative to ``|final|`` (2 % by default). Returns 0 if the signal is
    always inside, and NaN if it is still outside at the end of the record.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.metrics import settling_time
    >>> t = np.linspace(0, 10, 10001)
    >>> x = 1 - np.exp(-t)  # first order: 2 % band reached at ln(50) = 3.912 s
    >>> round(settling_time(t, x, 1.0), 2)  # the first sample inside for good, 1 ms grid
    3.91
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(signal, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError("t and signal must be 1-D arrays of the same length")
    outside = np.nonzero(np.abs(x - final) > band * abs(final))[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == t.size - 1:
        return math.nan
    return float(t[last + 1] - start)


def mean_ci95(values: ArrayLike) -> tuple[float, float, int]:
    """Mean, half-width of the 95 % Student-t confidence interval, and count.

    The half-width is 0 for a single value (a deterministic scenario).
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(v[0]), 0.0, 1
    half = float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return float(v.mean()), half, n
