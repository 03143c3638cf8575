"""Ride-comfort metrics: ISO 2631-1 Wk and EN 12299 Wb weighting, weighted RMS, VDV, MTVV
and crest factor, Sperling Wz and its weighting, EN 12299's mean comfort (vertical term).

Two forms of the frequency weighting share one analog definition
(:func:`weighting_sections`):

* offline, on a recorded 1-D signal: :func:`weighted_signal` applies the analog
  response ``W(j 2 pi f)`` exactly in the frequency domain, so the gain is exact at
  every frequency below Nyquist whatever the sampling rate;
* streaming, one sample (or one batch of samples) at a time: :class:`WeightingFilter`,
  the bilinear transform of each second-order section prewarped at its own corner
  frequency. It refuses sampling rates at which its gain would deviate from the analog
  gain by more than 1 % between 0.5 and 31.5 Hz (the bilinear transform squeezes the
  frequency axis near Nyquist; at 200 Hz the 100 Hz band edge sits on Nyquist). The env
  runs it at the integrator's sub-step rate, several kHz, where it is accurate.

The Wb implemented is EN 12299's (Q1 = 1/sqrt(2), Q2 = 0.63, Q3 = Q4 = 0.8, K = 0.4),
not BS 6841's, whose Q values differ.

``"Sperling"`` is the weighting B(f) of Sperling's vertical ride index Wz
(:func:`sperling_weighting`) as a filter, so a reward can follow Wz: B(f) is the gain of
a rational function of ``j f``, third order over second, realised here as a first-order
and a second-order section. The RMS ``a_B`` of the B-weighted acceleration gives
``Wz = (100 a_B)^(2/6.67)`` (a_B in m/s²; :func:`sperling_wz` integrates over 0.5-30 Hz only,
the filter over all frequencies, where B falls as f below 1 Hz and as 1/f above 10 Hz).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np
from numpy.polynomial.polynomial import polyval
from numpy.typing import ArrayLike, NDArray

from rail_env.files import run_command
from rail_env.params import is_number, near_choice, plain

WEIGHTINGS: tuple[str, ...] = ("Wk", "Wb", "Sperling")
# The weightings of ISO 2631-1's and EN 12299's measures (a_w, VDV, MTVV, crest factor)
ISO_WEIGHTINGS: tuple[str, ...] = ("Wk", "Wb")
WEIGHTING_NAMES: dict[str, str] = {
    "Wk": "ISO 2631-1 Wk",
    "Wb": "EN 12299 Wb",
    "Sperling": "Sperling's B(f)",
}

# The frequencies ISO 2631-1 assesses for comfort (the range of its Wk table, Table 3), Hz.
ISO_COMFORT_BAND = (0.5, 80.0)

# Band over which the streaming filter must match the analog gain, Hz.
ACCURACY_BAND = (0.5, 31.5)
ACCURACY_TOLERANCE = 0.01

Section = tuple[NDArray[np.float64], NDArray[np.float64], float]  # (num, den, corner Hz)


def check_weighting(weighting: str) -> str:
    """Return ``weighting`` if known, else raise ValueError listing the valid names."""
    if weighting not in WEIGHTINGS:
        raise ValueError(
            f"unknown weighting {weighting!r}; valid weightings: {list(WEIGHTINGS)}"
            f"{near_choice(weighting, WEIGHTINGS)}"
        )
    return weighting


def _w(f: float) -> float:
    return 2.0 * math.pi * f


@cache
def weighting_sections(weighting: str = "Wk") -> tuple[Section, ...]:
    """Analog second-order sections of a weighting, in s (rad/s), highest power first.

    Returns a tuple of ``(num, den, corner_hz)``: for Wk and Wb the band-limiting
    high-pass and low-pass, acceleration-velocity transition, upward step; for
    Sperling's B(f) a first-order high-pass (``num`` and ``den`` of degree 1, their
    leading coefficient 0) and a second-order low-pass with a zero.
    """
    check_weighting(weighting)
    if weighting == "Sperling":
        return _sperling_sections()
    if weighting == "Wk":
        f1, f2, f3, f4, q4, f5, q5, f6, q6 = 0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91
        q1 = q2 = 1.0 / math.sqrt(2.0)
        w1, w2, w3, w4, w5, w6 = map(_w, (f1, f2, f3, f4, f5, f6))
        # step: (w5/w6)^2 (1 + s/(Q5 w5) + s²/w5²)/(1 + s/(Q6 w6) + s²/w6²)
        step_num = np.array([1.0, w5 / q5, w5**2])
        step_den = np.array([1.0, w6 / q6, w6**2])
        transition_q = q4
    else:
        f1, f2, f3, f4, f5, f6 = 0.4, 100.0, 16.0, 16.0, 2.5, 4.0
        q1 = q2 = 1.0 / math.sqrt(2.0)
        transition_q, q3s, q4s, gain = 0.63, 0.8, 0.8, 0.4
        w1, w2, w3, w4, w5, w6 = map(_w, (f1, f2, f3, f4, f5, f6))
        # step: K (s²/w5² + s/(Q3 w5) + 1)/(s²/w6² + s/(Q4 w6) + 1)
        step_num = gain * (w6**2 / w5**2) * np.array([1.0, w5 / q3s, w5**2])
        step_den = np.array([1.0, w6 / q4s, w6**2])
    high_pass = (np.array([1.0, 0.0, 0.0]), np.array([1.0, w1 / q1, w1**2]), f1)
    low_pass = (np.array([0.0, 0.0, w2**2]), np.array([1.0, w2 / q2, w2**2]), f2)
    # transition: (1 + s/w3)/(1 + s/(Q w4) + s²/w4²)
    transition = (
        np.array([0.0, w4**2 / w3, w4**2]),
        np.array([1.0, w4 / transition_q, w4**2]),
        f4,
    )
    step = (step_num, step_den, math.sqrt(f5 * f6))
    return (high_pass, low_pass, transition, step)


def _sperling_sections() -> tuple[Section, ...]:
    """B(f) = 0.588 |(0.25 p² + sqrt(1.911) p) / (0.0368 p³ + 0.277 p² + 1.563 p + 1)|,
    p = j f (the square root of :func:`sperling_weighting`'s ratio, the zeros and poles
    in the left half-plane), as sections in s = 2 pi p."""
    poles = np.roots([0.0368, 0.277, 1.563, 1.0]) * 2.0 * math.pi  # rad/s, all stable
    real = float(-poles[np.isreal(poles)].real[0])  # one real pole: 0.72 Hz
    pair = poles[np.iscomplex(poles)][0]
    w0, sigma = float(abs(pair)), float(-pair.real)  # the pair: 6.13 Hz, damping 0.56
    # the denominator, 1 at s = 0: (1 + s/real) (1 + 2 sigma s/w0² + s²/w0²)
    high_pass = (np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, real]), real / (2.0 * math.pi))
    gain = 0.588 * real * w0**2 / (2.0 * math.pi)
    low_pass = (
        gain * np.array([0.0, 0.25 / (2.0 * math.pi), math.sqrt(1.911)]),
        np.array([1.0, 2.0 * sigma, w0**2]),
        w0 / (2.0 * math.pi),
    )
    return (high_pass, low_pass)


def weighting_response(f: ArrayLike, weighting: str = "Wk") -> NDArray[np.complex128]:
    """Complex analog frequency response ``W(j 2 pi f)`` of a weighting at ``f`` Hz.

    Examples
    --------
    >>> from rail_env.comfort import weighting_response
    >>> round(float(abs(weighting_response(6.3, "Wk"))), 3)
    1.054
    """
    s = 2j * np.pi * np.asarray(f, dtype=float)
    out = np.ones_like(s)
    for num, den, _ in weighting_sections(weighting):
        out = out * np.polyval(num, s) / np.polyval(den, s)
    return out


def weighted_signal(
    accel: ArrayLike, fs: float, weighting: str | None = "Wk"
) -> NDArray[np.float64]:
    """Frequency-weighted acceleration, by the analog weighting applied exactly in frequency.

    The signal is zero-padded to twice its length (so the response does not wrap
    around), transformed, multiplied by ``W(j 2 pi f)`` and transformed back. The gain is
    exact at every frequency below Nyquist; the phase is the analog filter's, so the
    result equals the causal analog filter's output up to the end effects of a finite
    record. The record is weighted as given: take off a measured record's mean (an
    accelerometer's 1 g) first, as :func:`ride_comfort` does, or its start and end ring.

    Parameters
    ----------
    accel : array_like, shape (n,)
        Acceleration, m/s², sampled at ``fs``.
    fs : float
        Sampling rate, Hz.
    weighting : {"Wk", "Wb", "Sperling"} or None
        None returns the signal unweighted.

    Examples
    --------
    A 1 m/s² sine at 8 Hz comes out, once the filter has settled, at ISO 2631-1 Table
    3's Wk factor for 8 Hz, 1.036:

    >>> import numpy as np
    >>> from rail_env.comfort import weighted_signal
    >>> fs = 1000.0
    >>> t = np.arange(0.0, 10.0, 1 / fs)
    >>> a_w = weighted_signal(np.sin(2 * np.pi * 8.0 * t), fs)
    >>> round(float(np.abs(a_w[5000:]).max()), 3)
    1.036
    """
    a = _check_signal(accel, fs)
    if weighting is None:
        return a.copy()
    n_fft = 2 * a.size
    spectrum = np.fft.rfft(a, n_fft)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs)
    return np.fft.irfft(spectrum * weighting_response(f, weighting), n_fft)[: a.size]


def weighted_rms(accel: ArrayLike, fs: float, weighting: str | None = "Wk") -> float:
    """Frequency-weighted RMS acceleration a_w (ISO 2631-1 / EN 12299), m/s².

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.comfort import weighted_rms, weighting_response
    >>> fs = 200.0
    >>> t = np.arange(0, 20, 1 / fs)
    >>> a = np.sin(2 * np.pi * 4.0 * t)  # 1 m/s² amplitude at 4 Hz
    >>> bool(abs(weighted_rms(a, fs) - abs(weighting_response(4.0)) / np.sqrt(2)) < 5e-3)
    True
    """
    a_w = weighted_signal(accel, fs, weighting)
    return float(np.sqrt(np.mean(a_w**2)))


def vdv(accel: ArrayLike, fs: float, weighting: str | None = "Wk") -> float:
    """Vibration dose value ``(integral a_w(t)^4 dt)^(1/4)`` (ISO 2631-1), m/s^1.75.

    ``weighting=None`` gives the unweighted dose.

    Examples
    --------
    A sine of amplitude A over T seconds has the dose ``A (3 T / 8)^(1/4)``:

    >>> import numpy as np
    >>> from rail_env.comfort import vdv
    >>> fs = 100.0
    >>> t = np.arange(0.0, 20.0, 1 / fs)
    >>> dose = vdv(np.sin(2 * np.pi * 4.0 * t), fs, weighting=None)
    >>> round(dose, 9), round((3 * 20.0 / 8) ** 0.25, 9)
    (1.65487546, 1.65487546)
    """
    a_w = weighted_signal(accel, fs, weighting)
    return float((np.sum(a_w**4) / fs) ** 0.25)


# ISO 2631-1, 6.3: the running RMS's integration time for the MTVV, s, and the ratios
# beyond which the basic method (a_w) may understate shocks and the additional methods
# (MTVV, VDV) matter; 6.2.1: the crest factor up to which the basic method normally is
# enough.
RUNNING_RMS_TAU = 1.0
MTVV_RATIO_LIMIT = 1.5
VDV_RATIO_LIMIT = 1.75
CREST_FACTOR_LIMIT = 9.0


def running_rms(
    accel: ArrayLike, fs: float, weighting: str | None = "Wk", tau: float = RUNNING_RMS_TAU
) -> NDArray[np.float64]:
    """Running RMS of the weighted acceleration at each sample (ISO 2631-1 eq. 4), m/s².

    ``a_w(t0) = (1/tau integral_{t0 - tau}^{t0} a_w(t)^2 dt)^(1/2)``, the linear
    integration over the last ``tau`` seconds (the record taken as at rest before it
    starts, as an episode is). Its largest value is the :func:`mtvv`. With ``weighting="Wb"``
    and ``tau=5`` it is EN 12299's vertical continuous comfort Cc_z, the 5-s RMS of the
    Wb-weighted floor acceleration.

    Parameters
    ----------
    accel : array_like, shape (n,)
        Acceleration, m/s², sampled at ``fs`` Hz.
    fs : float
        Sampling rate, Hz.
    weighting : {"Wk", "Wb"} or None
        None for a signal already weighted.
    tau : float
        Integration time, s (ISO 2631-1 recommends 1 s for the MTVV); at least one
        sample.

    Examples
    --------
    A constant 1 m/s² from the start: ``sqrt(t / tau)`` until the window is full.

    >>> import numpy as np
    >>> from rail_env.comfort import running_rms
    >>> rms = running_rms(np.ones(300), 100.0, weighting=None)
    >>> [round(float(rms[k]), 6) for k in (24, 49, 99, 299)]  # after 0.25, 0.5, 1 and 3 s
    [0.5, 0.707107, 1.0, 1.0]
    """
    a_w = weighted_signal(accel, fs, weighting)
    tau = plain(tau)
    window = round(tau * fs) if is_number(tau) and tau > 0 else 0
    if window < 1:
        raise ValueError(f"tau must be a finite time of at least one sample (s), got {tau!r}")
    energy = np.concatenate([[0.0], np.cumsum(a_w**2)])
    start = np.maximum(np.arange(1, a_w.size + 1) - window, 0)
    in_window = energy[1:] - energy[start]
    return np.sqrt(np.maximum(in_window, 0.0) / window)  # rounding can leave -1e-18


def mtvv(
    accel: ArrayLike, fs: float, weighting: str | None = "Wk", tau: float = RUNNING_RMS_TAU
) -> float:
    """Maximum transient vibration value, the largest :func:`running_rms` (ISO 2631-1
    eq. 6), m/s².

    ISO 2631-1 (6.3.3) has the additional methods matter when ``mtvv / a_w`` exceeds
    1.5 (:data:`MTVV_RATIO_LIMIT`) or ``vdv / (a_w T^(1/4))`` 1.75
    (:data:`VDV_RATIO_LIMIT`), with ``T`` the record's duration.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.comfort import mtvv
    >>> fs = 100.0
    >>> pulse = np.zeros(1000)
    >>> pulse[300:325] = 2.0  # 2 m/s² for 0.25 s of a 1-s window: 2 sqrt(0.25) = 1
    >>> round(mtvv(pulse, fs, weighting=None), 12)
    1.0
    """
    return float(running_rms(accel, fs, weighting, tau).max())


def crest_factor(accel: ArrayLike, fs: float, weighting: str | None = "Wk") -> float:
    """Peak over RMS of the weighted acceleration (ISO 2631-1 6.2.1); NaN if it is all
    zero. Up to 9 (:data:`CREST_FACTOR_LIMIT`) the basic method is normally enough.

    Examples
    --------
    A sine's is sqrt(2) (whole periods, sampled at its peaks):

    >>> import numpy as np
    >>> from rail_env.comfort import crest_factor
    >>> t = np.arange(0.0, 2.0, 1 / 100.0)
    >>> round(crest_factor(np.sin(2 * np.pi * 5.0 * t), 100.0, weighting=None), 12)
    1.414213562373
    """
    a_w = weighted_signal(accel, fs, weighting)
    rms = float(np.sqrt(np.mean(a_w**2)))
    return float(np.abs(a_w).max() / rms) if rms > 0 else math.nan


# Beyond a shock accelerometer's range (100,000 g): no measured record's value, but a
# corrupt one (ride_comfort refuses it; 1e300's fourth power, VDV's, overflows).
MAX_ACCEL = 1e6  # m/s²

# EN 12299's mean comfort (standard method): RMS over consecutive 5-s intervals of a
# 5-min test zone, their 95th percentile per axis, N_MV = 6 sqrt(ax95² + ay95² + az95²).
MEAN_COMFORT_INTERVAL = 5.0  # s
MEAN_COMFORT_ZONE = 300.0  # s: 60 intervals
# EN 12299's scale of N_MV: below 1 very comfortable, below 2 comfortable, ...
MEAN_COMFORT_SCALE: tuple[tuple[float, str], ...] = (
    (1.0, "very comfortable"),
    (2.0, "comfortable"),
    (4.0, "medium"),
    (5.0, "uncomfortable"),
    (math.inf, "very uncomfortable"),
)


def mean_comfort_vertical(
    accel: ArrayLike, fs: float, weighting: str | None = "Wb"
) -> dict[str, Any]:
    """EN 12299's mean comfort (standard method), its vertical term, per 5-min zone.

    The RMS of the Wb-weighted floor acceleration over each whole 5-s interval from the
    record's start; in each zone of 60 intervals their 95th percentile a_zP95 (m/s²,
    NumPy's linear percentile) and the vertical term of N_MV, 6 a_zP95. N_MV itself adds
    the lateral and longitudinal terms (Wd-weighted, which a vertical model has not), so
    it is at least this.

    Returns a dict: ``intervals`` (the whole 5-s intervals used), ``zone_n_mv_vertical``
    (each zone's term: one per whole 5-min zone, the intervals past the last whole zone
    left out; a record shorter than one zone is one zone of the intervals it has), and
    ``a_zp95``, ``n_mv_vertical`` and ``scale`` (its place on N_MV's scale) of the worst
    zone. None for each figure of a record shorter than one interval.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.comfort import mean_comfort_vertical, weighting_response
    >>> fs = 200.0
    >>> t = np.arange(0, 300, 1 / fs)
    >>> figures = mean_comfort_vertical(0.5 * np.sin(2 * np.pi * 4.0 * t), fs)  # 0.5 m/s², 4 Hz
    >>> figures["intervals"], figures["scale"]
    (60, 'comfortable')
    >>> expected = 6 * 0.5 / np.sqrt(2) * abs(weighting_response(4.0, "Wb"))
    >>> bool(abs(figures["n_mv_vertical"] - expected) < 1e-3 * expected)
    True
    """
    a_w = weighted_signal(accel, fs, weighting)
    per_interval = max(1, round(MEAN_COMFORT_INTERVAL * float(fs)))
    count = a_w.size // per_interval
    per_zone = round(MEAN_COMFORT_ZONE / MEAN_COMFORT_INTERVAL)
    if count == 0:
        return {
            "intervals": 0,
            "zone_n_mv_vertical": [],
            "a_zp95": None,
            "n_mv_vertical": None,
            "scale": None,
        }
    if count >= per_zone:
        count -= count % per_zone  # whole zones only
    blocks = a_w[: count * per_interval].reshape(count, per_interval)
    rms = np.sqrt(np.mean(blocks**2, axis=1))
    zones = rms.reshape(-1, min(count, per_zone))
    a_zp95 = np.percentile(zones, 95.0, axis=1)
    worst = float(a_zp95.max())
    index = 6.0 * worst
    return {
        "intervals": count,
        "zone_n_mv_vertical": (6.0 * a_zp95).tolist(),
        "a_zp95": worst,
        "n_mv_vertical": index,
        # an overflowed index (NaN or inf: values past 1e154, whose squares overflow): last band
        "scale": next(
            (label for bound, label in MEAN_COMFORT_SCALE if index < bound),
            MEAN_COMFORT_SCALE[-1][1],
        ),
    }


def sperling_weighting(f: ArrayLike) -> NDArray[np.float64]:
    """Sperling's vertical weighting B(f) (f in Hz), as in EN 12299 Annex / UIC 513.

    Examples
    --------
    Its largest weight, 0.81, is at 5.2 Hz, where the body feels vertical vibration
    most:

    >>> from rail_env.comfort import sperling_weighting
    >>> sperling_weighting([1.0, 4.0, 10.0]).round(3).tolist()
    [0.489, 0.773, 0.493]
    """
    f = np.asarray(f, dtype=float)
    return 0.588 * np.sqrt(
        (1.911 * f**2 + (0.25 * f**2) ** 2)
        / ((1.0 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2)
    )


SPERLING_BAND = (0.5, 30.0)
# Sperling's scale of Wz for ride comfort (vibration sensitivity): its marks, each a value
# of Wz and the feeling it stands for.
SPERLING_SCALE: tuple[tuple[float, str], ...] = (
    (1.0, "just noticeable"),
    (2.0, "clearly noticeable"),
    (2.5, "more pronounced but not unpleasant"),
    (3.0, "strong but tolerable"),
    (3.25, "very irregular"),
    (3.5, "extremely irregular, unpleasant"),
    (4.0, "extremely unpleasant"),
)


def sperling_scale(wz: float) -> str | None:
    """Where ``wz`` lies on Sperling's scale of ride comfort (:data:`SPERLING_SCALE`),
    between two of its marks; None for NaN (an undefined Wz).

    Examples
    --------
    >>> from rail_env.comfort import sperling_scale
    >>> sperling_scale(2.3)
    'between 2 (clearly noticeable) and 2.5 (more pronounced but not unpleasant)'
    >>> sperling_scale(2.0), sperling_scale(0.6), sperling_scale(4.2)
    ('2 (clearly noticeable)', 'below 1 (just noticeable)', 'above 4 (extremely unpleasant)')
    """
    if not math.isfinite(wz):
        return None
    marks = [f"{mark:g} ({feeling})" for mark, feeling in SPERLING_SCALE]
    values = [mark for mark, _ in SPERLING_SCALE]
    for i, mark in enumerate(values):
        if math.isclose(wz, mark, abs_tol=5e-4):  # at a mark as printed (4 digits)
            return marks[i]
        if wz < mark:
            return f"below {marks[0]}" if i == 0 else f"between {marks[i - 1]} and {marks[i]}"
    return f"above {marks[-1]}"


def sperling_wz(accel: ArrayLike, fs: float) -> float:
    """Sperling ride index Wz (vertical) of an acceleration record.

    ``Wz = (integral G_a(f) B(f)^2 df)^(1/6.67)`` with ``G_a`` the one-sided
    power spectral density of the acceleration in (cm/s²)²/Hz, integrated over
    0.5-30 Hz (the band of the Sperling method). 1 is just noticeable, 2.5 is more
    pronounced but not unpleasant, 3.5 extremely irregular, 4 extremely unpleasant.

    Parameters
    ----------
    accel : array_like, shape (n,)
        Acceleration, m/s².
    fs : float
        Sampling rate, Hz.

    Returns
    -------
    float
        Wz, or NaN if no frequency line of the record falls in 0.5-30 Hz (a record of
        a few samples, say): such a record says nothing of the ride, and 0 would read as
        a perfect one.

    Examples
    --------
    A sine of amplitude A (cm/s²) at f puts ``A² / 2`` in band, so
    ``Wz = (A² B(f)² / 2)^(1/6.67)``:

    >>> import numpy as np
    >>> from rail_env.comfort import sperling_weighting, sperling_wz
    >>> fs = 100.0
    >>> t = np.arange(0.0, 20.0, 1 / fs)
    >>> wz = sperling_wz(0.1 * np.sin(2 * np.pi * 4.0 * t), fs)  # 10 cm/s² at 4 Hz
    >>> round(wz, 9), round(float(10.0**2 * sperling_weighting(4.0) ** 2 / 2) ** (1 / 6.67), 9)
    (1.664008683, 1.664008683)
    """
    from scipy import signal  # here, not at the top: its import takes 1.5 s, the envs' path

    a = _check_signal(accel, fs) * 100.0  # cm/s²
    # Periodogram of the whole record (rectangular window): a sine of amplitude A lands
    # A²/2 in its bins, whatever its phase, so the integral is the mean square in band.
    f, psd = signal.periodogram(a, fs=fs, window="boxcar", detrend="constant")
    band = (f >= SPERLING_BAND[0]) & (f <= SPERLING_BAND[1])
    if not band.any():  # too short (or too coarse) a record to resolve any of the band
        return math.nan
    df = f[1] - f[0]
    weighted_ms = float(np.sum(psd[band] * sperling_weighting(f[band]) ** 2) * df)
    return weighted_ms ** (1.0 / 6.67)


def _check_rate(fs: Any) -> float:
    """``fs`` as a float, or ValueError unless a finite number > 0 (a bool, a str and None
    too: ``True`` would be 1 Hz)."""
    fs = plain(fs)  # np.float32(200.0) is 200 Hz
    if not (is_number(fs) and fs > 0):
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    return float(fs)


def _check_signal(accel: ArrayLike, fs: float) -> NDArray[np.float64]:
    a = np.asarray(accel, dtype=float)
    if a.ndim != 1 or a.size < 1:  # one sample: an episode of one control step
        raise ValueError(f"accel must be a 1-D array of at least 1 sample, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("accel contains NaN or infinite values")
    _check_rate(fs)
    return a


def _check_bound(
    a: NDArray[np.float64], fs: float, given: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``a`` (a record less its mean), or ValueError naming the sample, and its value in
    the record as ``given``, where ``a`` exceeds :data:`MAX_ACCEL`."""
    peak = int(np.argmax(np.abs(a)))
    if abs(a[peak]) > MAX_ACCEL:
        raise ValueError(
            f"accel reaches {given[peak]:.3g} m/s² at sample {peak} ({peak / fs:.6g} s into the "
            f"record), beyond any accelerometer's range ({MAX_ACCEL:.0e} m/s², about "
            "100,000 g): another quantity, or a corrupt value"
        )
    return a


def _discrete_sos(weighting: str, fs: float) -> NDArray[np.float64]:
    """Bilinear transform of each section, prewarped at its corner (kept below Nyquist)."""
    rows = []
    for num, den, corner in weighting_sections(weighting):
        prewarp = min(corner, 0.25 * fs)
        # s = k (z - 1)/(z + 1) with k = w0 / tan(w0 / (2 fs)) maps w0 exactly.
        w0 = 2.0 * math.pi * prewarp
        k = w0 / math.tan(w0 / (2.0 * fs))
        rows.append(_bilinear_biquad(num, den, k))
    return np.array(rows)


def _bilinear_biquad(num: NDArray[np.float64], den: NDArray[np.float64], k: float) -> list[float]:
    """Substitute s = k (z-1)/(z+1) into a 2nd-order section; return an SOS row.

    A first-order section (``num[0] == den[0] == 0``) gives a first-order row (its
    z^-2 coefficients 0), not a biquad with a pole and a zero at z = -1."""
    if num[0] == 0.0 and den[0] == 0.0:
        # (c1 s + c0) (z + 1) in powers of z^-1
        b1, a1 = (np.array([p[1] * k + p[2], p[2] - p[1] * k]) for p in (num, den))
        return [*(b1 / a1[0]), 0.0, 1.0, a1[1] / a1[0], 0.0]

    # (b2 s² + b1 s + b0) with s = k(z-1)/(z+1), times (z+1)², in powers of z^-1.
    def sub(p: NDArray[np.float64]) -> NDArray[np.float64]:
        c2, c1, c0 = p
        return np.array(
            [
                c2 * k**2 + c1 * k + c0,
                -2.0 * c2 * k**2 + 2.0 * c0,
                c2 * k**2 - c1 * k + c0,
            ]
        )

    b, a = sub(num), sub(den)
    return [*(b / a[0]), *(a / a[0])]


def sos_state_space(sos: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, float]:
    """State-space of a cascade of biquads, each in transposed direct form II.

    Built section by section (not through one high-order polynomial, whose
    coefficients span twenty decades for these weightings). A first-order row (``b2 =
    a2 = 0``) has one state.
    """
    orders = [1 if b2 == 0.0 and a2 == 0.0 else 2 for _, _, b2, _, _, a2 in sos]
    n = sum(orders)
    a_ss, b_ss, c_ss = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    d_ss = 1.0
    j = 0
    # Running output y = c_ss x + d_ss u of the cascade so far.
    for order, (b0, b1, b2, _, a1, a2) in zip(orders, sos, strict=True):
        # Section input is the previous output: u_i = c_ss x + d_ss u.
        a_ss[j, :] += (b1 - a1 * b0) * c_ss
        a_ss[j, j] = -a1
        b_ss[j] += (b1 - a1 * b0) * d_ss
        if order == 2:
            a_ss[j + 1, :] += (b2 - a2 * b0) * c_ss
            a_ss[j, j + 1] = 1.0
            a_ss[j + 1, j] = -a2
            b_ss[j + 1] += (b2 - a2 * b0) * d_ss
        c_new = b0 * c_ss
        c_new[j] += 1.0
        c_ss, d_ss = c_new, b0 * d_ss
        j += order
    return a_ss, b_ss, c_ss, d_ss


@cache  # a pure function of two scalars, 1 ms a call; each env with drawn parameters asks
def streaming_gain_error(weighting: str, fs: float) -> float:
    """Largest relative gain error of :class:`WeightingFilter` at ``fs`` over 0.5-31.5 Hz."""
    sos = _discrete_sos(weighting, fs)
    f = np.geomspace(*ACCURACY_BAND, 200)
    f = f[f < 0.45 * fs]
    # H(z) of the cascade at z = exp(2j pi f / fs) (scipy.signal.sosfreqz's value, without
    # importing scipy.signal, 1.5 s, into every env's construction)
    z_inv = np.exp(-2j * np.pi * f / fs)
    sections = polyval(z_inv, sos[:, :3].T) / polyval(z_inv, sos[:, 3:].T)
    h = np.prod(sections, axis=0)
    analog = np.abs(weighting_response(f, weighting))
    return float(np.max(np.abs(np.abs(h) / analog - 1.0)))


class WeightingFilter:
    """Streaming (causal, stateful) Wk, Wb or Sperling weighting filter, batched.

    Parameters
    ----------
    weighting : {"Wk", "Wb", "Sperling"}
    fs : float
        Sampling rate, Hz. It must be high enough for the digital gain to stay within
        1 % of the analog gain over 0.5-31.5 Hz (about 1 kHz or more); a lower rate
        raises ValueError. For recorded data at a low rate use :func:`weighted_signal`.
    batch_shape : tuple of int
        Shape of the batch filtered in parallel (``()`` for a single signal).

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.comfort import WeightingFilter
    >>> filt = WeightingFilter("Wk", fs=4000.0, batch_shape=(2,))
    >>> out = filt.step(np.array([1.0, -1.0]))
    >>> out.shape
    (2,)
    >>> filt.reset()
    """

    def __init__(self, weighting: str, fs: float, batch_shape: tuple[int, ...] = ()) -> None:
        check_weighting(weighting)
        fs = _check_rate(fs)
        error = streaming_gain_error(weighting, fs)
        if error > ACCURACY_TOLERANCE:
            raise ValueError(
                f"fs = {fs:g} Hz is too low for a streaming {weighting} filter: its gain would "
                f"deviate from the analog weighting by {100 * error:.1f} % within "
                f"{ACCURACY_BAND[0]}-{ACCURACY_BAND[1]} Hz (limit 1 %); filter at the "
                "integrator's sub-step rate, or use weighted_signal() on recorded data"
            )
        self.weighting = weighting
        self.fs = float(fs)
        self.batch_shape = tuple(batch_shape)
        self.a, self.b, self.c, self.d = self.state_space()
        self.state = np.zeros((*self.batch_shape, self.a.shape[0]))

    def state_space(self) -> tuple[NDArray, NDArray, NDArray, float]:
        """Discrete state-space ``x+ = A x + B a, y = C x + D a`` of the filter."""
        return sos_state_space(_discrete_sos(self.weighting, self.fs))

    @property
    def n_states(self) -> int:
        """Number of internal states (8 for Wk and Wb, 3 for Sperling)."""
        return self.a.shape[0]

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Zero the internal state (of the batch entries where ``mask`` is true)."""
        if mask is None:
            self.state[...] = 0.0
        else:
            self.state[np.asarray(mask, dtype=bool)] = 0.0

    def step(self, accel: ArrayLike) -> NDArray[np.float64]:
        """Filter one sample per batch entry; returns the weighted acceleration."""
        u = np.asarray(accel, dtype=float)
        y = self.state @ self.c + self.d * u
        self.state = self.state @ self.a.T + u[..., None] * self.b
        return y

    def filter(self, accel: ArrayLike) -> NDArray[np.float64]:
        """Filter a whole record ``(n, *batch_shape)`` sample by sample, keeping the state."""
        return np.stack([self.step(sample) for sample in np.asarray(accel, dtype=float)])


def beyond_basic_method(
    a_w: ArrayLike, vdv_value: ArrayLike, mtvv_value: ArrayLike, crest: ArrayLike, duration: float
) -> NDArray[np.bool_]:
    """Where a record passes ISO 2631-1's limits for a_w alone (6.2.1, 6.3.3): a crest
    factor above :data:`CREST_FACTOR_LIMIT`, MTVV / a_w above :data:`MTVV_RATIO_LIMIT` or
    VDV / (a_w T^(1/4)) above :data:`VDV_RATIO_LIMIT`, T the record's ``duration`` (s).
    Elementwise over records (m/s², m/s^1.75, m/s²); an a_w of 0 gives no ratio."""
    a_w = np.asarray(a_w, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(
            (np.asarray(crest) > CREST_FACTOR_LIMIT)
            | (np.asarray(mtvv_value) / a_w > MTVV_RATIO_LIMIT)
            | (np.asarray(vdv_value) / (a_w * duration**0.25) > VDV_RATIO_LIMIT)
        )


def ride_comfort(accel: ArrayLike, fs: float, weighting: str = "Wk") -> dict[str, Any]:
    """Every comfort figure of one vertical acceleration record (m/s², ``fs`` Hz).

    Returns a dict: ``duration`` (s), ``weighted_rms_accel`` (a_w, m/s²), ``vdv``
    (m/s^1.75), ``mtvv`` (m/s²), ``crest_factor``, ``sperling_wz`` and its place on
    Sperling's scale, ``sperling_scale`` (:func:`sperling_scale`), ISO 2631-1's ratios
    ``mtvv_ratio`` (MTVV / a_w) and ``vdv_ratio`` (VDV / (a_w T^(1/4))),
    ``basic_method_enough``: whether the record stays within ISO's limits for a_w alone
    (crest factor 9, ratios 1.5 and 1.75), None if a_w is 0; and EN 12299's vertical
    mean comfort, always Wb-weighted (:func:`mean_comfort_vertical`): ``en12299_intervals``,
    ``en12299_zone_n_mv_vertical``, and the worst zone's ``en12299_a_zp95`` (m/s²),
    ``en12299_n_mv_vertical`` and ``en12299_scale``.

    The record's mean, ``mean_removed`` (m/s²), is taken off first: an accelerometer
    at rest reads 1 g (9.81 m/s²), and a logger may have a bias. That is no vibration,
    and the weighting's high-pass would turn the record's start and end into two
    steps of it: 1 g so read a_w 0.07 m/s² as 0.28 in a 60-s ride, VDV 0.22 as 3.5.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.comfort import ride_comfort
    >>> t = np.arange(0, 20, 1 / 200)
    >>> figures = ride_comfort(np.sin(2 * np.pi * 8.0 * t), fs=200.0)  # 1 m/s² at 8 Hz
    >>> round(float(figures["weighted_rms_accel"] * np.sqrt(2)), 2)  # ISO's Wk at 8 Hz: 1.036
    1.04
    >>> figures["basic_method_enough"]
    True
    >>> with_gravity = ride_comfort(9.80665 + np.sin(2 * np.pi * 8.0 * t), fs=200.0)
    >>> round(float(with_gravity["weighted_rms_accel"] * np.sqrt(2)), 2)
    1.04
    """
    given = _check_signal(accel, fs)
    mean = float(given.mean())
    a = _check_bound(given - mean, fs, given)  # gravity or a bias, not vibration
    if fs / 2 < ISO_COMFORT_BAND[0]:  # MTVV's 1-s window would be under one sample, too
        raise ValueError(
            f"a record sampled at {fs:.3g} Hz holds no frequency of ISO 2631-1's comfort "
            f"range ({ISO_COMFORT_BAND[0]:g}-{ISO_COMFORT_BAND[1]:g} Hz): sample at "
            f"{2 * ISO_COMFORT_BAND[1]:g} Hz or faster"
        )
    if weighting not in ISO_WEIGHTINGS:
        raise ValueError(
            f"unknown weighting {weighting!r} for ISO 2631-1's and EN 12299's measures; "
            f"valid: {list(ISO_WEIGHTINGS)} (Sperling's Wz is sperling_wz, in the figures)"
        )
    weighted = weighted_signal(a, fs, weighting)  # once, for the four measures of it
    a_w = weighted_rms(weighted, fs, weighting=None)
    duration = a.size / fs
    figures: dict[str, Any] = {
        "duration": duration,
        "mean_removed": mean,
        "weighted_rms_accel": a_w,
        "vdv": vdv(weighted, fs, weighting=None),
        "mtvv": mtvv(weighted, fs, weighting=None),
        "crest_factor": crest_factor(weighted, fs, weighting=None),
        "sperling_wz": sperling_wz(a, fs),
    }
    figures["sperling_scale"] = sperling_scale(figures["sperling_wz"])
    ratios = (
        (figures["mtvv"] / a_w, figures["vdv"] / (a_w * duration**0.25))
        if a_w > 0
        else (math.nan, math.nan)
    )
    figures["mtvv_ratio"], figures["vdv_ratio"] = ratios
    beyond = beyond_basic_method(
        a_w, figures["vdv"], figures["mtvv"], figures["crest_factor"], duration
    )
    # None for an all-zero record: no ratio is defined
    figures["basic_method_enough"] = not bool(beyond) if a_w > 0 else None
    wb = (weighted, None) if weighting == "Wb" else (a, "Wb")
    for key, value in mean_comfort_vertical(wb[0], fs, wb[1]).items():
        figures[f"en12299_{key}"] = value
    return figures


# An a_w (m/s²) no ride reaches: 10 times the top of ISO 2631-1's comfort scale (> 2
# m/s², extremely uncomfortable). A record above it is in mm/s² or cm/s², most likely.
IMPLAUSIBLE_AW = 20.0


def record_rate(time: NDArray[np.float64], path: object) -> float:
    """The sampling rate of a record's ``time`` column, Hz; ValueError if its steps are not
    uniform (the weighting and the running RMS assume one rate: resample first)."""
    steps = np.diff(time)
    step = float(np.median(steps))
    # A logger's Unix time (1.7e9 s) is resolved to 2.4e-7 s in a float: its 1-ms
    # steps vary by that much, as written to the millisecond.
    resolution = 4 * float(np.spacing(np.max(np.abs(time))))
    if np.max(np.abs(steps - step)) > max(1e-6 * step, resolution):
        raise ValueError(
            f"{path}: the time steps are not uniform ({steps.min():.6g} to {steps.max():.6g} s); "
            "resample the record to one rate first, or give --fs for rows taken as uniform"
        )
    # From the whole span, to the digits the times resolve: 200 Hz, not the
    # 200.00000000000426 of rounding, and 1000 Hz of Unix times, not 1000.07.
    span = float(time[-1] - time[0])
    digits = int(np.clip(-np.log10(max(resolution, 1e-300) / span), 6, 12))
    return float(f"{(time.size - 1) / span:.{digits}g}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """``python -m rail_env.comfort RECORD.csv``: the comfort figures of a measured (or
    exported) vertical acceleration record, by the same filters the envs and
    ``evaluate.py`` use."""
    import argparse
    import json
    import sys
    from pathlib import Path

    from rail_env.records import STANDARD_GRAVITY, read_columns

    parser = argparse.ArgumentParser(
        prog="python -m rail_env.comfort",
        description="ISO 2631-1 / EN 12299 weighted RMS, VDV, MTVV, crest factor, "
        "Sperling Wz and EN 12299's vertical mean comfort of a vertical acceleration record "
        "(CSV: a header naming a 'time' column in s and the acceleration column in m/s², "
        "or in the unit its name gives: 'az (g)', 'az (mm/s²)', 'time (ms)'; '#' lines are "
        "comments; tab-separated is read too, and semicolon-separated with decimal commas). "
        "The record's mean (an accelerometer's 1 g) is taken off first.",
    )
    parser.add_argument("record", type=Path, help="the CSV (or tab- or semicolon-separated) file")
    parser.add_argument(
        "--column", default="accel", help="the acceleration column's name (default: accel)"
    )
    parser.add_argument(
        "--time-column", default="time", help="the time column's name, in s (default: time)"
    )
    parser.add_argument(
        "--fs",
        type=float,
        default=None,
        help="sampling rate, Hz, for a record without a time column (with one, the two must "
        "agree, unless its steps are uneven: its rows are then taken as uniform)",
    )
    parser.add_argument(
        "--weighting",
        choices=ISO_WEIGHTINGS,
        default="Wk",
        help="weighting of a_w, VDV and MTVV: Wk (ISO 2631-1, vertical) or Wb (EN 12299) "
        "(default: Wk)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    column, time = args.column.strip().lower(), args.time_column.strip().lower()
    if column == time:
        parser.error(f"--column {args.column!r} names the acceleration, not the time")
    try:
        if args.fs is not None:
            if not (math.isfinite(args.fs) and args.fs > 0):
                raise ValueError(f"--fs must be a sampling rate > 0 Hz, got {args.fs}")
            wanted = {time: "s", column: "m/s²"}
            read = read_columns(args.record, wanted, "record", optional=(time,))
            accel, fs = read[column], args.fs
            if time in read:  # a time column too: it must agree
                try:
                    rate = record_rate(read[time], args.record)
                except ValueError:  # uneven (or restarting) steps: the rows as uniform
                    rate = fs
                if abs(rate / fs - 1) > 1e-3:
                    raise ValueError(
                        f"--fs {fs:g} Hz, but the record's time column {time!r} is sampled "
                        f"at {rate:g} Hz; leave out --fs"
                    )
        else:
            hint = (
                "; name the columns with --column and --time-column, or give --fs (Hz) for "
                "a record without a time column"
            )
            read = read_columns(args.record, {time: "s", column: "m/s²"}, "record", time, hint)
            accel, fs = read[column], record_rate(read[time], args.record)
        if fs / 2 < ISO_COMFORT_BAND[0] and args.fs is None:  # 200 Hz timed in ms, say
            raise ValueError(
                f"{args.record}: its time column gives {fs:.3g} Hz, too slow for any "
                f"comfort figure (ISO 2631-1's range starts at {ISO_COMFORT_BAND[0]:g} Hz); "
                f"if the column is in milliseconds, name it '{time} (ms)'"
            )
        figures = ride_comfort(accel, fs, args.weighting)
    except ValueError as exc:
        parser.error(str(exc))
    if figures["weighted_rms_accel"] > IMPLAUSIBLE_AW:  # mm/s² or cm/s² read as m/s²
        print(
            f"{parser.prog}: warning: a_w {figures['weighted_rms_accel']:.4g} m/s² is beyond "
            f"any ride's (ISO 2631-1 calls above 2 m/s² extremely uncomfortable): if the "
            f"column is in mm/s² or cm/s², name its unit in the header, '{column} (mm/s²)'",
            file=sys.stderr,
        )
    if abs(abs(figures["mean_removed"]) - 1) < 0.05:  # 1 g, in a column read in m/s²
        print(
            f"{parser.prog}: warning: a mean of {figures['mean_removed']:.3g} m/s² is an "
            "accelerometer's 1 g, if the column is in g: then every figure is "
            f"{STANDARD_GRAVITY:g} times too small; name its unit in the header, '{column} (g)'",
            file=sys.stderr,
        )
    if args.json:
        strict = {  # JSON has no NaN: an undefined figure is null
            k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in figures.items()
        }
        print(json.dumps({"record": str(args.record), "fs": fs, **strict}, indent=1))
        return figures
    lines = [
        f"{args.record}: {accel.size} samples at {fs:.6g} Hz ({figures['duration']:.6g} s), "
        f"weighting {args.weighting}",
        f"  a_w (weighted RMS)     {figures['weighted_rms_accel']:.4g} m/s²",
        f"  VDV                    {figures['vdv']:.4g} m/s^1.75",
        f"  MTVV (1-s running RMS) {figures['mtvv']:.4g} m/s²",
        f"  crest factor           {figures['crest_factor']:.4g}",
        f"  Sperling Wz            {figures['sperling_wz']:.4g}"
        + (f": {figures['sperling_scale']} on its scale" if figures["sperling_scale"] else ""),
        f"  ISO 2631-1: MTVV / a_w {figures['mtvv_ratio']:.3g} (limit {MTVV_RATIO_LIMIT}), "
        f"VDV / (a_w T^¼) {figures['vdv_ratio']:.3g} (limit {VDV_RATIO_LIMIT}), crest factor "
        f"limit {CREST_FACTOR_LIMIT:g}: "
        + {
            True: "a_w alone describes the record",
            False: "past a limit, so quote MTVV and VDV with a_w",
            None: "a_w is 0 (an all-zero record), so no ratio is defined",
        }[figures["basic_method_enough"]],
    ]
    mean = figures["mean_removed"]
    if abs(mean) >= 0.01:  # gravity, or a bias: said, as it was taken off
        g = mean / STANDARD_GRAVITY
        lines.insert(
            1,
            f"  the record's mean, {mean:.4g} m/s² ({g:.3f} g"
            + (": an accelerometer's gravity, most likely" if abs(abs(g) - 1) < 0.05 else "")
            + "), taken off before weighting: it is no vibration",
        )

    interval, zone = f"{MEAN_COMFORT_INTERVAL:g}-s", f"{MEAN_COMFORT_ZONE / 60:g}-min"
    zones = figures["en12299_zone_n_mv_vertical"]
    if figures["en12299_intervals"]:
        lines.append(
            f"  EN 12299 (Wb), {figures['en12299_intervals']} {interval} intervals"
            + (f" in {len(zones)} {zone} zones, the worst" if len(zones) > 1 else "")
            + f": a_zP95 {figures['en12299_a_zp95']:.4g} m/s², vertical term of N_MV "
            f"{figures['en12299_n_mv_vertical']:.3g} (alone, {figures['en12299_scale']} on "
            "N_MV's scale; N_MV adds the lateral and longitudinal terms)"
        )
        if len(zones) > 1:
            lines.append("  N_MV's vertical term by zone: " + ", ".join(f"{z:.3g}" for z in zones))
        if figures["duration"] < MEAN_COMFORT_ZONE:
            lines.append(
                f"  note: EN 12299 takes the percentile over a {zone} zone of "
                f"{MEAN_COMFORT_ZONE / MEAN_COMFORT_INTERVAL:g} intervals; this record "
                f"has {figures['en12299_intervals']}"
            )
    else:
        lines.append(
            f"  EN 12299 mean comfort: undefined, the record is shorter than one {interval} "
            "interval"
        )
    if not math.isfinite(figures["sperling_wz"]):
        lines.append(
            "  note: Sperling Wz is undefined: no frequency line of the record (1/T apart, up "
            f"to fs/2) falls in its {SPERLING_BAND[0]:g}-{SPERLING_BAND[1]:g} Hz band"
        )
    cut = [  # a band the record's Nyquist frequency ends short of
        f"{name} ({top:g} Hz)"
        for name, top in (
            ("ISO 2631-1's comfort range", ISO_COMFORT_BAND[1]),
            ("Sperling's band", SPERLING_BAND[1]),
        )
        if fs / 2 < top
    ]
    if cut:
        lines.append(
            f"  note: at {fs:.6g} Hz the record holds frequencies up to {fs / 2:.6g} Hz, below "
            "the top of " + " and of ".join(cut) + ": the figures leave out any vibration "
            f"above {fs / 2:.6g} Hz (sample at {2 * ISO_COMFORT_BAND[1]:g} Hz or faster for "
            "the whole range)"
            # an accelerometer at 10 Hz or less is rare; a time column in ms read as s is not
            + (
                f"; if the time column is in milliseconds, name it '{time} (ms)'"
                if fs <= 10 and args.fs is None
                else ""
            )
        )
    if figures["duration"] < RUNNING_RMS_TAU:
        lines.append(
            f"  note: the record is shorter than MTVV's {RUNNING_RMS_TAU:g}-s window: its MTVV "
            "spreads the record's energy over the whole window"
        )
    print("\n".join(lines))
    return figures


if __name__ == "__main__":
    run_command(main)
