"""Metrics of recorded signals: settling time, confidence intervals (of means, paired of
ratios) and frequency-response (transmissibility) estimates."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from rail_env.params import is_number, plain


def settling_time(
    t: ArrayLike, signal: ArrayLike, final: float, band: float = 0.02, start: float = 0.0
) -> float:
    """Time after ``start`` from which ``signal`` stays within ``band`` of ``final``.

    The band is relative to ``|final|`` (2 % by default). The last exit from the band is
    interpolated linearly between the last sample outside and the first inside, so the
    time is not rounded up to the sampling grid (at evaluate.py's 10 ms, the passive
    coach's 1.481 s of REFERENCE §1 would read 1.49 s). Returns 0 if the signal is
    always inside, and NaN if it is still outside at the end of the record.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.metrics import settling_time
    >>> t = np.linspace(0, 10, 1001)  # 10 ms samples, as evaluate.py records
    >>> x = 1 - np.exp(-t)  # first order: in the 2 % band from ln(50) = 3.912 s on
    >>> round(settling_time(t, x, 1.0), 3)
    3.912
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(signal, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError("t and signal must be 1-D arrays of the same length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError("t and signal must be finite (a NaN would count as inside the band)")
    final, band, start = plain(final), plain(band), plain(start)  # NumPy: their numbers
    if not is_number(start):
        raise ValueError(f"start must be a finite time, s, got {start!r}")
    if not (is_number(final) and final != 0):
        raise ValueError(
            f"final must be a finite value other than 0, got {final!r}: the band is relative "
            "to |final|, so a signal settling to 0 has none (every sample off 0 is outside)"
        )
    if not (is_number(band) and band > 0):
        raise ValueError(f"band must be a finite fraction > 0 of |final|, got {band!r}")
    deviation = x - final
    limit = band * abs(final)
    outside = np.nonzero(np.abs(deviation) > limit)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == t.size - 1:
        return math.nan
    d_out, d_in = deviation[last], deviation[last + 1]
    edge = math.copysign(limit, d_out)  # the band's edge it crossed last
    fraction = (d_out - edge) / (d_out - d_in)  # in (0, 1]: d_in is inside the band
    return float(t[last] + fraction * (t[last + 1] - t[last]) - start)


def mean_ci95(values: ArrayLike) -> tuple[float, float, int]:
    """Mean, half-width of the 95 % Student-t confidence interval, and count.

    Non-finite values are left out (a settling time that never came, say), and the count
    is of those kept; with none kept all three are NaN, NaN, 0. The half-width is 0 for a
    single value (a deterministic scenario).

    Examples
    --------
    Three values (the NaN left out) with a standard deviation of 1: Student's t for 2
    degrees of freedom, 4.30265 (its table), times ``1 / sqrt(3)``:

    >>> from rail_env.metrics import mean_ci95
    >>> mean, half, n = mean_ci95([1.0, 2.0, 3.0, float("nan")])
    >>> mean, round(half, 5), round(4.30265 / 3**0.5, 5), n
    (2.0, 2.48414, 2.48414, 3)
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


def ratio_ci95(values: ArrayLike, references: ArrayLike) -> tuple[float, float, int]:
    """Ratio of the means of paired samples, the half-width of its 95 % interval, count.

    ``values[i]`` and ``references[i]`` are measured on the same episode (the same
    track), so the interval is paired: the delta method's linearisation of the ratio
    estimator, ``R = mean(x) / mean(y)`` with standard error
    ``std(x - R y) / (sqrt(n) mean(y))``, and Student's t with n - 1 degrees of freedom.
    Pairs with a non-finite member are left out; the half-width is 0 for one pair.

    Examples
    --------
    >>> from rail_env.metrics import ratio_ci95
    >>> ratio, half, n = ratio_ci95([0.8, 1.7, 2.3], [1.0, 2.0, 3.0])
    >>> round(ratio, 4), round(half, 4), n  # about 20 % less on every episode
    (0.8, 0.1242, 3)
    """
    x = np.asarray(values, dtype=float)
    y = np.asarray(references, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"values and references must be 1-D and paired, got {x.shape}, {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    n = int(x.size)
    if n == 0 or y.mean() == 0:
        return math.nan, math.nan, n
    ratio = float(x.mean() / y.mean())
    if n == 1:
        return ratio, 0.0, 1
    residual = x - ratio * y
    se = residual.std(ddof=1) / (math.sqrt(n) * abs(y.mean()))
    return ratio, float(stats.t.ppf(0.975, n - 1) * se), n


def transmissibility(
    inputs: ArrayLike, outputs: ArrayLike, fs: float, nperseg: int = 512
) -> tuple[NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]:
    """H1 estimate of the frequency response from ``inputs`` to ``outputs``, over records.

    ``inputs`` and ``outputs`` are ``(samples, records)`` (or 1-D, one record), sampled
    at ``fs`` Hz: for the coach's displacement transmissibility, the track level and
    the coach displacement of each episode. The cross- and auto-spectra (Welch, Hann
    windows of ``nperseg`` samples, linear trends removed) are summed over the records
    before dividing, ``H1 = sum Pxy / sum Pxx``, which is unbiased by noise on the
    output; the coherence says where the estimate holds (1 for a noiseless linear
    system).

    Returns
    -------
    f, h, coherence : ndarray
        Frequencies (Hz), the complex response, and the magnitude-squared coherence.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.metrics import transmissibility
    >>> x = np.random.default_rng(0).normal(size=4096)
    >>> f, h, coh = transmissibility(x, 0.5 * x, fs=100.0)
    >>> bool(np.allclose(np.abs(h), 0.5)), bool(np.allclose(coh, 1.0))
    (True, True)
    """
    from scipy import signal

    x = np.asarray(inputs, dtype=float)
    y = np.asarray(outputs, dtype=float)
    if x.shape != y.shape or x.ndim not in (1, 2):
        raise ValueError(
            f"inputs and outputs must be paired 1-D or 2-D records, got {x.shape}, {y.shape}"
        )
    if x.ndim == 1:
        x, y = x[:, None], y[:, None]
    n = min(nperseg, x.shape[0])
    kw = {"fs": fs, "nperseg": n, "detrend": "linear", "axis": 0}
    f, pxy = signal.csd(x, y, **kw)
    _, pxx = signal.welch(x, **kw)
    _, pyy = signal.welch(y, **kw)
    sxy, sxx, syy = pxy.sum(axis=1), pxx.sum(axis=1), pyy.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = sxy / sxx
        coherence = np.abs(sxy) ** 2 / (sxx * syy)
    return f, h, coherence


def band_limited_staircase(values: ArrayLike, dt: float, per_step: int) -> NDArray[np.float64]:
    """A staircase, ``values[k]`` held over ``(k dt, (k + 1) dt]``, as a record of
    ``per_step`` samples a step would hold it after an ideal anti-aliasing filter: every
    frequency below half its rate kept exactly, none above (none folded back). Samples
    at ``dt / per_step, 2 dt / per_step, ..., K dt``; the record taken as periodic, as
    the comfort measures' Fourier transforms take it.

    Sampling the staircase itself instead would fold back its steps' content: Sperling's
    Wz of the tuned PID's coach on an ideal actuator 0.6 % too high at 1 kHz, 4.6 % at
    100 Hz.

    Examples
    --------
    Held samples of a cosine: the staircase's cosine is ``sinc(f dt)`` as large and half
    a step late.

    >>> import numpy as np
    >>> from rail_env.metrics import band_limited_staircase
    >>> dt, k = 0.01, np.arange(100)
    >>> fine = band_limited_staircase(np.cos(2 * np.pi * 20.0 * k * dt), dt, 10)
    >>> t = np.arange(1, 1001) * dt / 10
    >>> amplitude = 2 * np.mean(fine * np.cos(2 * np.pi * 20.0 * (t - dt / 2)))
    >>> round(float(amplitude), 4), round(float(np.sinc(20.0 * dt)), 4)
    (0.9355, 0.9355)
    """
    g = np.asarray(values, dtype=float)
    if g.ndim != 1 or g.size == 0:
        raise ValueError(f"values must be a 1-D array of held values, got shape {g.shape}")
    if not (is_number(dt) and dt > 0) or not (isinstance(per_step, int) and per_step >= 1):
        raise ValueError(f"dt must be > 0 s and per_step an integer >= 1, got {dt!r}, {per_step!r}")
    n_held, n = g.size, g.size * per_step
    f = np.fft.fftfreq(n, d=dt / per_step)
    # the staircase's Fourier coefficients: its held values' DFT, sinc(f dt) as large,
    # half a step late; then a shift of one sample (the record starts at dt / per_step)
    coefficients = (
        np.fft.fft(g)[np.round(f * n_held * dt).astype(int) % n_held]
        * np.sinc(f * dt)
        * np.exp(-1j * np.pi * f * dt + 2j * np.pi * f * dt / per_step)
    )
    if n % 2 == 0:
        coefficients[n // 2] = 0.0  # the Nyquist line: kept by neither side of the filter
    return np.fft.ifft(coefficients).real * per_step
