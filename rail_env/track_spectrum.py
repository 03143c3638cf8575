"""A track profile's spectrum against the FRA and German ones the envs synthesise.

Which random track is a measured section like? :func:`spectrum_fit` estimates the
profile's one-sided spatial PSD G(n) (m³, n in cycles/m; Welch, averaged in third-octave
bands) over the wavelengths that every spectrum of :data:`rail_env.tracks.SPECTRA`
covers and the record resolves (3-150 m at most), and compares it with each spectrum's
:func:`rail_env.tracks.psd`: its level (the mean ratio) and its shape (the spread of
the ratio across the bands). The nearest spectrum is the one the profile departs from
least, in the RMS of the log ratio: the ``--spectrum`` to train on, or the
``--random-track`` to evaluate on, for tracks like it.

``python -m rail_env.track_spectrum section.csv`` prints the comparison
(``--plot psd.png`` draws it, ``--json`` gives the figures).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_env.tracks import GERMAN_WAVELENGTHS, SPECTRA, psd, warn_if_steep
from rail_env.user_warnings import warnings_said_once

# Every spectrum covers these wavelengths (the German ones' band lies inside FRA's).
COMMON_WAVELENGTHS = GERMAN_WAVELENGTHS  # m: 3 to 150
BANDS_PER_OCTAVE = 3
MIN_BANDS = 3  # fewer third-octave bands than this: too short a record to compare
# EN 13848-1's wavelength ranges of the longitudinal level, m
EN13848_RANGES: dict[str, tuple[float, float]] = {
    "D1": (3.0, 25.0),
    "D2": (25.0, 70.0),
    "D3": (70.0, 150.0),
}
SURE_LENGTH = 1000.0  # m: shorter sections were put in a neighbouring class at times
# RMS log10 departure above which a profile is like none of the spectra (a factor of
# 3.2): sections of the envs' own tracks, 300 m to 2 km, departed 0.29 at most
LIKE_NONE = 0.5


class ProfileTooShort(ValueError):
    """A profile too short or too coarse for the band compared."""


@dataclass(frozen=True)
class SpectrumMatch:
    """How a profile's PSD compares with one spectrum's over the common band.

    Attributes
    ----------
    spectrum : str
        A name of :data:`rail_env.tracks.SPECTRA`.
    level_ratio : float
        The profile's PSD over the spectrum's, geometric mean over the bands (1: the
        same level; the RMS level scales as its square root).
    spread : float
        Standard deviation over the bands of ``log10`` of that ratio: 0 for the same
        shape.
    distance : float
        RMS over the bands of ``log10`` of the ratio, ``sqrt(log10(level_ratio)² +
        spread²)``: how far the profile is from the spectrum, level and shape together.
    """

    spectrum: str
    level_ratio: float
    spread: float
    distance: float


@dataclass(frozen=True)
class SpectrumFit:
    """A profile's PSD in third-octave bands and its match with every spectrum.

    Attributes
    ----------
    frequencies : ndarray
        Centre spatial frequency of each band, cycles/m.
    psd : ndarray
        The profile's mean one-sided PSD in each band, m³.
    wavelengths : tuple of float
        The band compared, shortest and longest wavelength, m.
    rms_level : float
        The profile's RMS level over that band (from its PSD), m.
    range_rms : dict of str to float
        The RMS level in EN 13848-1's wavelength ranges of the longitudinal level, D1
        (3-25 m), D2 (25-70 m) and D3 (70-150 m), m, from the PSD with sharp band
        edges (the standard's filters roll off instead); only the ranges the record
        resolves.
    matches : list of SpectrumMatch
        One per spectrum, nearest first.
    """

    frequencies: NDArray[np.float64]
    psd: NDArray[np.float64]
    wavelengths: tuple[float, float]
    rms_level: float
    range_rms: dict[str, float]
    matches: list[SpectrumMatch]

    @property
    def nearest(self) -> SpectrumMatch:
        """The spectrum the profile departs from least."""
        return self.matches[0]


def spectrum_fit(
    distance: ArrayLike, level: ArrayLike, wavelengths: tuple[float, float] | None = None
) -> SpectrumFit:
    """Compare a profile's PSD with each spectrum's.

    Parameters
    ----------
    distance : array_like
        Distance along the track, m, increasing. An uneven spacing is resampled,
        linearly, at the median step.
    level : array_like
        Vertical level, m. A linear trend (a gradient) is removed first.
    wavelengths : (float, float), optional
        The band to compare over, shortest and longest wavelength, m, within 3-150 m
        (default: all of it). For a record a recording car has filtered, its band:
        ``(3, 25)`` for EN 13848-1's D1.

    Raises
    ------
    ValueError
        If the profile is too short or too coarse to resolve three third-octave bands
        of the 3-150 m wavelengths.

    Examples
    --------
    A profile synthesised from FRA class 4 is nearest FRA class 4, at its level:

    >>> import numpy as np
    >>> from rail_env.tracks import random_profile
    >>> from rail_env.track_spectrum import spectrum_fit
    >>> x, z = random_profile("fra4", 5000.0, 0.25, np.random.default_rng(1))
    >>> fit = spectrum_fit(x, z)
    >>> fit.nearest.spectrum, round(fit.nearest.level_ratio, 1)
    ('fra4', 1.0)
    >>> sorted(m.spectrum for m in fit.matches[1:3])  # then the classes either side
    ['fra3', 'fra5']
    """
    shortest, longest = COMMON_WAVELENGTHS if wavelengths is None else wavelengths
    lowest, highest = COMMON_WAVELENGTHS
    if not (lowest <= shortest < longest <= highest):
        raise ValueError(
            f"wavelengths must lie within {lowest:g}-{highest:g} m (where every spectrum is "
            f"defined), shortest first, got {shortest:g} and {longest:g}"
        )
    x = np.asarray(distance, dtype=float)
    z = np.asarray(level, dtype=float)
    if x.ndim != 1 or x.shape != z.shape or x.size < 2:
        raise ValueError("distance and level must be 1-D arrays of the same length, >= 2")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        raise ValueError("distance and level must be finite")
    steps = np.diff(x)
    if np.any(steps <= 0):
        raise ValueError("distance must increase from sample to sample")
    dx = float(np.median(steps))
    if np.ptp(steps) > 1e-6 * dx:  # uneven: onto a uniform grid at the usual step
        grid = x[0] + dx * np.arange(math.floor((x[-1] - x[0]) / dx) + 1)
        z, x = np.interp(grid, x, z), grid
    from scipy.signal import welch

    length = x[-1] - x[0]
    # Segments of half the record at most (a power of 2, for the FFT), so that Welch
    # averages at least three of them with its half overlap.
    per_segment = 2 ** math.floor(math.log2(max(2.0, 0.5 * z.size)))
    with np.errstate(over="ignore", invalid="ignore"):
        n, g = welch(z, fs=1.0 / dx, nperseg=per_segment, detrend="linear")
    if not np.all(np.isfinite(g)):
        raise ValueError(
            f"the levels (up to {np.max(np.abs(z)):.3g} m) overflow the PSD: give them in m"
        )
    # A Hann window's lowest bins leak: keep above 3 bins; below Nyquist / 2.5, where
    # the recording's own anti-alias filter may act.
    low = max(1.0 / longest, 3.0 / (per_segment * dx))
    high = min(1.0 / shortest, 0.2 / dx)
    # bands of about a third of an octave each, spanning the band exactly
    bands = math.floor(BANDS_PER_OCTAVE * math.log2(high / low) + 0.5) if high > low else 0
    if bands < MIN_BANDS:
        # segments of a quarter of the record at worst (low = 12 / length), and the
        # highest frequency a 0.5-m spacing allows (0.2 / 0.5 m, capped at 1 / 3 m)
        best_high = min(1.0 / shortest, 0.2 / 0.5)
        needed = 12.0 * 2 ** ((MIN_BANDS - 0.5) / BANDS_PER_OCTAVE) / best_high
        raise ProfileTooShort(
            f"a profile of {length:.4g} m sampled every {dx:.4g} m resolves too few of "
            f"the {shortest:g}-{longest:g} m wavelengths to compare with the spectra "
            f"({MIN_BANDS} third octaves at least): give a section of {needed:.0f} m or "
            f"more, sampled every 0.5 m or closer (2 km or more for the whole band)"
        )
    edges = np.geomspace(low, high, bands + 1)
    centres: list[float] = []
    means: list[float] = []
    targets: dict[str, list[float]] = {s: [] for s in SPECTRA}
    for lo, hi in itertools.pairwise(edges):
        inside = (n >= lo) & (n < hi)
        if not inside.any():  # a band narrower than the bins, at the lowest frequencies
            continue
        centres.append(math.sqrt(lo * hi))
        means.append(float(g[inside].mean()))
        for s in SPECTRA:
            targets[s].append(float(psd(s, n[inside]).mean()))
    measured = np.array(means)
    if len(measured) < MIN_BANDS or not np.all(measured > 0):
        raise ValueError(
            f"the profile's PSD is zero in part of the {1 / high:.3g}-{1 / low:.3g} m "
            "wavelengths (a constant or piecewise-linear level?): nothing to compare"
        )
    n_low, n_high = edges[0], edges[-1]

    def band_rms(lowest: float, highest: float) -> float:  # cycles/m
        return math.sqrt(float(np.sum(g[(n >= lowest) & (n < highest)]) * (n[1] - n[0])))

    rms = band_rms(n_low, n_high)
    resolved = 3.0 / (per_segment * dx)  # the lowest frequency kept, as for the bands
    range_rms = {
        name: band_rms(1.0 / longer, 1.0 / shorter)
        for name, (shorter, longer) in EN13848_RANGES.items()
        if 1.0 / longer >= resolved * (1 - 1e-9) and 1.0 / shorter <= 0.2 / dx
    }
    matches = []
    for s in SPECTRA:
        ratio = np.log10(measured / np.array(targets[s]))
        mean, spread = float(ratio.mean()), float(ratio.std())
        matches.append(SpectrumMatch(s, 10.0**mean, spread, math.hypot(mean, spread)))
    matches.sort(key=lambda m: m.distance)
    return SpectrumFit(
        frequencies=np.array(centres),
        psd=measured,
        wavelengths=(float(1.0 / n_high), float(1.0 / n_low)),
        rms_level=rms,
        range_rms=range_rms,
        matches=matches,
    )


def nearest_in_words(distance: ArrayLike, level: ArrayLike) -> str:
    """Which spectrum a profile is nearest, in words, for a report; or why it cannot say.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import random_profile
    >>> from rail_env.track_spectrum import nearest_in_words
    >>> x, z = random_profile("german-low", 2000.0, 0.25, np.random.default_rng(0))
    >>> nearest_in_words(x, z)
    'its PSD is nearest german-low (1.04 times its level over 3-150 m)'
    >>> nearest_in_words(x[:100], z[:100])
    'too short to compare its PSD with the spectra (3-150 m)'
    >>> nearest_in_words(x, np.zeros_like(x))[:68]
    "not compared with the spectra: the profile's PSD is zero in part of "
    >>> sine = 0.001 * np.sin(2 * np.pi * x / 20.0)  # a 20-m wave alone
    >>> nearest_in_words(x, sine)[:68]
    'its PSD over 3-150 m is like none of the spectra (the nearest, fra6,'
    """
    low, high = COMMON_WAVELENGTHS
    try:
        fit = spectrum_fit(distance, level)
    except ProfileTooShort:
        return f"too short to compare its PSD with the spectra ({low:g}-{high:g} m)"
    except ValueError as exc:  # no power in part of the band (a flat level), say
        return f"not compared with the spectra: {exc}"
    best, (shortest, longest) = fit.nearest, fit.wavelengths
    if best.distance > LIKE_NONE:
        return (
            f"its PSD over {shortest:.3g}-{longest:.3g} m is like none of the spectra (the "
            f"nearest, {best.spectrum}, departs from it by a factor of "
            f"{10**best.distance:.2g} in RMS over the bands)"
        )
    x = np.asarray(distance, dtype=float)
    unsure = x[-1] - x[0] < SURE_LENGTH
    caveat = f"; under {SURE_LENGTH / 1000:g} km, a neighbouring class is possible"
    caveat = caveat if unsure else ""
    return (
        f"its PSD is nearest {best.spectrum} ({best.level_ratio:.2f} times its level over "
        f"{shortest:.3g}-{longest:.3g} m{caveat})"
    )


def _inverse(value: ArrayLike) -> ArrayLike:
    """Wavelength of a spatial frequency and back (the plot's second axis)."""
    with np.errstate(divide="ignore"):
        return 1.0 / np.asarray(value, dtype=float)


def plot(fit: SpectrumFit, path: Any, title: str = "") -> None:
    """Draw the profile's band PSD over the spectra's curves into ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rail_env.files import atomic_path

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    n = np.geomspace(fit.frequencies[0] / 1.3, fit.frequencies[-1] * 1.3, 200)
    for k, s in enumerate(SPECTRA):
        style = "--" if s.startswith("german") else "-"
        ax.loglog(n, psd(s, n), style, lw=0.8, color=f"C{k}", label=s)
    ax.loglog(fit.frequencies, fit.psd, "ko-", lw=1.6, ms=3, label="the profile")
    ax.set_xlabel("spatial frequency (cycles/m)")
    top = ax.secondary_xaxis("top", functions=(_inverse, _inverse))
    top.set_xlabel("wavelength (m)")
    ax.set_ylabel("one-sided PSD G(n) (m³)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(title or f"nearest: {fit.nearest.spectrum}")  # above the wavelength axis
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


@warnings_said_once("python -m rail_env.track_spectrum")
def main(argv: list[str] | None = None) -> SpectrumFit:
    """``python -m rail_env.track_spectrum PROFILE.csv``: which of the envs' spectra a
    measured profile is nearest."""
    import argparse
    import json
    from pathlib import Path

    from rail_env.files import escape_unencodable_output
    from rail_env.tracks import ProfileTrack

    parser = argparse.ArgumentParser(
        prog="python -m rail_env.track_spectrum",
        description="Compare a track profile's PSD with the FRA classes 1-6 and the "
        "German low and high spectra over the 3-150 m wavelengths, and name the nearest "
        "(a CSV with 'distance' and 'level' columns, m, as evaluate.py --profile reads).",
    )
    parser.add_argument("profile", type=Path, help="the profile CSV")
    parser.add_argument(
        "--wavelengths",
        type=float,
        nargs=2,
        default=None,
        metavar=("SHORTEST", "LONGEST"),
        help="compare over these wavelengths only, m, within 3-150 (default: all): for a "
        "record filtered to a band, 3 25 for EN 13848-1's D1",
    )
    parser.add_argument("--plot", type=Path, default=None, help="draw the PSDs into this PNG")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    try:
        track = ProfileTrack.from_csv(args.profile, speed=1.0)  # the speed plays no part
        warn_if_steep(track, str(args.profile))  # levels in mm read as m, say
        band = (args.wavelengths[0], args.wavelengths[1]) if args.wavelengths else None
        fit = spectrum_fit(track.distance, track.levels, band)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    if args.plot is not None:
        try:
            plot(fit, args.plot, title=f"{args.profile.name}: nearest {fit.nearest.spectrum}")
        except OSError as exc:
            parser.error(f"cannot write {args.plot}: {exc.strerror or exc}")
    if args.json:
        print(
            json.dumps(
                {
                    "profile": str(args.profile),
                    "wavelengths_m": list(fit.wavelengths),
                    "rms_level_m": fit.rms_level,
                    "en13848_range_rms_m": fit.range_rms,
                    "nearest": fit.nearest.spectrum,
                    "matches": [m.__dict__ for m in fit.matches],
                },
                indent=2,
            )
        )
        return fit
    escape_unencodable_output()
    x = track.distance
    print(
        f"{args.profile}: {x[-1] - x[0]:.6g} m, {x.size} samples; compared over "
        f"{fit.wavelengths[0]:.3g}-{fit.wavelengths[1]:.3g} m wavelengths "
        f"({fit.psd.size} third-octave bands), RMS level there {1000 * fit.rms_level:.3g} mm"
    )
    ranges = ", ".join(
        f"{name} ({low:g}-{high:g} m) "
        + (f"{1000 * fit.range_rms[name]:.3g} mm" if name in fit.range_rms else "not resolved")
        for name, (low, high) in EN13848_RANGES.items()
    )
    print(f"RMS level in EN 13848-1's ranges (from the PSD, sharp band edges): {ranges}")
    print(f"{'spectrum':<13}{'PSD / its':>10}{'spread':>8}{'distance':>10}")
    for m in fit.matches:
        print(f"{m.spectrum:<13}{m.level_ratio:>10.3g}{m.spread:>8.3f}{m.distance:>10.3f}")
    print(
        "PSD / its: the profile's PSD over the spectrum's (geometric mean over the bands); "
        "spread and distance: the standard deviation and RMS of its log10 over the bands"
    )
    best = fit.nearest
    if best.distance > LIKE_NONE:
        print(
            f"note: the profile is like none of the spectra: the nearest departs from it "
            f"by a factor of {10**best.distance:.2g} in RMS over the bands (sections of "
            f"the envs' own tracks, 300 m to 2 km: 2 at most); a random track of "
            f"{best.spectrum} would not stand for it. A record filtered to a band of "
            "wavelengths (by a recording car, say) compares over that band alone: "
            "--wavelengths 3 25 for D1"
        )
        return fit
    if x[-1] - x[0] < SURE_LENGTH:
        print(
            f"note: a section under {SURE_LENGTH:g} m may be taken for a neighbouring "
            "class: of 160 synthetic sections (20 of each spectrum), 45 of 300 m and 5 of "
            "600 m were put nearest another spectrum, none of 1 or 2 km"
        )
    print(
        f"nearest: {best.spectrum} (the profile's PSD {best.level_ratio:.2f} times its); "
        f"for random tracks like it: train.py --spectrum {best.spectrum}, or "
        f"evaluate.py --random-track {best.spectrum}@SPEED"
    )
    return fit


if __name__ == "__main__":
    from rail_env.files import run_command

    run_command(main)
