"""Track inputs: the paper's step, an isolated bump or dip, random irregularity, measured profiles.

Every track is a function of time ``level(t)`` in metres (vectorised over ``t``), with
the times of its discontinuities in ``breakpoints`` so the integrator can split a
sub-step there. Spatial tracks (bump, random, profile) run at a vehicle ``speed`` in
m/s: ``level(t) = z(x = speed * t)``.

Random irregularity follows one-sided spatial PSDs ``G(n)`` in m³ (m² per cycle/m) at
spatial frequency ``n`` in cycles/m, so the variance is the integral of G over the band:

* ``fra1`` ... ``fra6``: US FRA vertical profile classes (Fryba's form), wavelengths
  1.524-304.8 m; class 6 is the best track;
* ``german-low``, ``german-high``: ORE B176 low/high interference spectra, given in
  rad/m and converted as ``G(n) = 2 pi S(2 pi n)``; wavelengths 3-150 m.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_env.files import write_text_atomic
from rail_env.params import is_number, near_choice
from rail_env.records import NotIncreasing, read_columns
from rail_env.user_warnings import UnitWarning, warn_user

SPECTRA: tuple[str, ...] = (
    "fra1",
    "fra2",
    "fra3",
    "fra4",
    "fra5",
    "fra6",
    "german-low",
    "german-high",
)

_FRA_A = {1: 15.53e-8, 2: 8.85e-8, 3: 4.92e-8, 4: 2.75e-8, 5: 1.57e-8, 6: 0.98e-8}  # m³
_FRA_OMEGA1, _FRA_OMEGA2 = 0.0233, 0.131  # 1/m
_GERMAN_AV = {"german-low": 4.032e-7, "german-high": 1.080e-6}  # m² rad/m
_GERMAN_OMEGA_C, _GERMAN_OMEGA_R = 0.8246, 0.0206  # rad/m

FRA_WAVELENGTHS = (1.524, 304.8)  # m
GERMAN_WAVELENGTHS = (3.0, 150.0)  # m


def check_spectrum(spectrum: str) -> str:
    """Return ``spectrum`` if known, else raise ValueError listing the valid names."""
    if spectrum not in SPECTRA:
        raise ValueError(
            f"unknown spectrum {spectrum!r}; valid spectra: {list(SPECTRA)}"
            f"{near_choice(spectrum, SPECTRA)}"
        )
    return spectrum


def wavelength_band(spectrum: str) -> tuple[float, float]:
    """Wavelength band (shortest, longest) of a spectrum, m."""
    return GERMAN_WAVELENGTHS if check_spectrum(spectrum).startswith("german") else FRA_WAVELENGTHS


def psd(spectrum: str, n: ArrayLike) -> NDArray[np.float64]:
    """Target one-sided spatial PSD ``G(n)``, m³, at spatial frequency ``n`` (cycles/m).

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.integrate import quad
    >>> from rail_env.tracks import psd
    >>> var, _ = quad(lambda n: float(psd("german-low", n)), 1 / 150, 1 / 3, limit=200)
    >>> round(1e3 * float(np.sqrt(var)), 1)  # RMS over 3-150 m, mm
    2.9
    """
    check_spectrum(spectrum)
    n = np.asarray(n, dtype=float)
    if np.any(n <= 0):
        raise ValueError("spatial frequencies n must be > 0 cycles/m")
    if spectrum.startswith("fra"):
        a = _FRA_A[int(spectrum[3:])]
        w1, w2 = _FRA_OMEGA1, _FRA_OMEGA2
        return a * w2**2 * (n**2 + w1**2) / (n**4 * (n**2 + w2**2))
    av = _GERMAN_AV[spectrum]
    omega = 2.0 * np.pi * n
    wc, wr = _GERMAN_OMEGA_C, _GERMAN_OMEGA_R
    s_rad = av * wc**2 / ((omega**2 + wr**2) * (omega**2 + wc**2))
    return 2.0 * np.pi * s_rad


def velocity_model(
    spectrum: str, speed: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Rational model of the track *velocity* ``d level / dt`` of a spectrum at ``speed``.

    ``xi' = F xi + g w``, ``velocity = h xi``, with ``w`` unit-intensity white noise, so
    the velocity's one-sided PSD is ``2 |H(j 2 pi f)|^2`` with ``H(s) = h (sI - F)^-1 g``.
    ``H`` is the spectrum's own rational shape in time (``f = speed n``; the FRA form's
    track-velocity pole at zero is moved to the band's longest wavelength, so the model
    is stationary) times first-order cuts at the band's edges. Within the band, away
    from its edges, it follows ``(2 pi f)^2 psd(spectrum, f / speed) / speed``. A
    controller that knows the track's statistics (LQG) uses it as its disturbance model.

    Returns
    -------
    F, g, h : ndarray
        ``(k, k)`` in 1/s, ``(k,)`` and ``(k,)`` (velocity in m/s).

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import psd, velocity_model
    >>> f_mat, g, h = velocity_model("fra4", speed=30.0)
    >>> f = 2.0  # Hz, inside the band (0.1-20 Hz at 30 m/s)
    >>> resp = h @ np.linalg.solve(2j * np.pi * f * np.eye(len(g)) - f_mat, g)
    >>> target = (2 * np.pi * f) ** 2 * psd("fra4", f / 30.0) / 30.0
    >>> round(float(2 * abs(resp) ** 2 / target), 2)
    0.99
    """
    from scipy import signal

    check_spectrum(spectrum)
    _positive("speed", speed)
    longest, shortest = wavelength_band(spectrum)[::-1]
    w_lo, w_hi = 2 * np.pi * speed / longest, 2 * np.pi * speed / shortest  # rad/s
    if spectrum.startswith("fra"):
        # G_v(f) = 16 pi^4 A W2^2 v^3 (w^2 + w1^2) / (w^2 (w^2 + w2^2)), w = 2 pi f
        a = _FRA_A[int(spectrum[3:])]
        w1, w2 = 2 * np.pi * speed * _FRA_OMEGA1, 2 * np.pi * speed * _FRA_OMEGA2
        gain = math.sqrt(8.0 * np.pi**4 * a * _FRA_OMEGA2**2 * speed**3)
        num, den = np.array([gain, gain * w1]), np.polymul([1.0, w_lo], [1.0, w2])
    else:
        # G_v(f) = 2 pi Av Wc^2 v^3 w^2 / ((w^2 + wr^2) (w^2 + wc^2)), times a high-pass at w_lo
        av = _GERMAN_AV[spectrum]
        wr, wc = speed * _GERMAN_OMEGA_R, speed * _GERMAN_OMEGA_C
        gain = math.sqrt(np.pi * av * _GERMAN_OMEGA_C**2 * speed**3)
        num = np.array([gain, 0.0, 0.0])
        den = np.polymul(np.polymul([1.0, wr], [1.0, wc]), [1.0, w_lo])
    num, den = np.polymul(num, [w_hi]), np.polymul(den, [1.0, w_hi])
    f_mat, g, h, d = signal.tf2ss(num, den)
    if abs(float(d.squeeze())) > 0:
        raise AssertionError("the track velocity model must be strictly proper")
    return f_mat, g[:, 0], h[0]


# The largest random profile synthesised at once: an hour at 100 m/s, sampled as the env
# does (a twentieth of the shortest wavelength), is 5 M points.
MAX_PROFILE_POINTS = 50_000_000


def _profile_points(length: float, dx: float, longest: float) -> int:
    """How many points :func:`random_profile` synthesises (an even count); ValueError
    if more than :data:`MAX_PROFILE_POINTS`."""
    n_points = math.ceil(max(length, longest) / dx)
    n_points += n_points % 2
    if n_points > MAX_PROFILE_POINTS:
        raise ValueError(
            f"a random profile of {length:g} m sampled every {dx:g} m needs {n_points:,} "
            f"points, more than the {MAX_PROFILE_POINTS:,} (about 0.4 GB an array) allowed; "
            "shorten it (for an env: episode_seconds x speed) or sample it more coarsely"
        )
    return n_points


def random_profile(
    spectrum: str,
    length: float,
    dx: float,
    rng: np.random.Generator,
    wavelengths: tuple[float, float] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Synthesise a random vertical profile with one-sided PSD ``psd(spectrum, n)``.

    Sum of cosines with uniform random phases, one per frequency line
    ``n_k = k / L`` of the band, amplitude ``sqrt(2 G(n_k) dn)``, evaluated by an
    inverse real FFT. The profile is periodic over ``L = len(x) * dx``.

    Parameters
    ----------
    spectrum : str
        One of :data:`SPECTRA`.
    length : float
        Profile length, m. It is raised to the spectrum's longest wavelength if shorter.
    dx : float
        Spacing, m; at most a quarter of the shortest wavelength.
    rng : numpy.random.Generator
        Source of the random phases (the same generator state gives the same profile).
    wavelengths : (float, float), optional
        Band (shortest, longest), m; default the spectrum's own.

    Returns
    -------
    x, z : ndarray
        Distance and level, m; ``z`` has zero mean.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import random_profile
    >>> x, z = random_profile("fra4", 1000.0, 0.25, np.random.default_rng(0))
    >>> float(x[1] - x[0]), len(x)
    (0.25, 4000)
    """
    check_spectrum(spectrum)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    lo, hi = wavelengths if wavelengths is not None else wavelength_band(spectrum)
    if not (0 < lo < hi):
        raise ValueError(f"wavelength band must satisfy 0 < shortest < longest, got {(lo, hi)}")
    if not (math.isfinite(dx) and 0 < dx <= lo / 4):
        raise ValueError(f"dx must be in (0, {lo / 4:g}] m for wavelengths >= {lo:g} m, got {dx!r}")
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be > 0 m, got {length!r}")
    n_points = _profile_points(length, dx, hi)
    scale, band = _line_scales(spectrum, n_points, dx, lo, hi)
    phase = rng.uniform(0.0, 2.0 * np.pi, scale.size)  # every line's: the same stream
    lines = np.zeros(scale.size, dtype=np.complex128)
    # exp only in the band (a tenth of the lines; the others' amplitude is 0)
    lines[band] = scale[band] * np.exp(1j * phase[band])
    z = np.fft.irfft(lines, n_points)
    x = np.arange(n_points, dtype=np.float64) * dx
    return x, z


@functools.lru_cache(maxsize=64)
def _line_scales(
    spectrum: str, n_points: int, dx: float, lo: float, hi: float
) -> tuple[NDArray, slice]:
    """``N a_k / 2`` of :func:`random_profile`'s frequency lines (read-only; the same for
    every profile of one spectrum, length and spacing, so kept), and the slice of the
    lines in the band (the others are 0).

    irfft of X gives (1/N) sum_k X_k e^{...} with conjugate symmetry: a cosine of
    amplitude a_k and phase phi is X_k = N a_k/2 e^{i phi}.
    """
    total = n_points * dx
    n = np.arange(n_points // 2 + 1) / total
    band = (n >= 1.0 / hi) & (n <= 1.0 / lo)
    amplitude = np.zeros(n.size)
    amplitude[band] = np.sqrt(2.0 * psd(spectrum, n[band]) / total)
    scale = 0.5 * n_points * amplitude
    scale.flags.writeable = False
    inside = np.flatnonzero(band)  # one run of lines: n increases
    return scale, slice(int(inside[0]), int(inside[-1]) + 1)


@dataclass(frozen=True)
class StepTrack:
    """The paper's step: the level is ``amplitude`` for ``t >= step_time``, else 0.

    Parameters
    ----------
    amplitude : float
        m. ``1.0`` is the paper's unit step; 10 mm is a realistic rail joint.
    step_time : float
        s, >= 0.

    Examples
    --------
    >>> from rail_env.tracks import StepTrack
    >>> joint = StepTrack(amplitude=0.01, step_time=0.5)
    >>> joint.level([0.4, 0.5, 0.6]).tolist()  # m; up at the step's instant
    [0.0, 0.01, 0.01]
    >>> float(joint.level(0.5, left=True))  # its left limit, for RK4's split sub-step
    0.0
    """

    amplitude: float = 0.01
    step_time: float = 0.0

    def __post_init__(self) -> None:
        _finite("amplitude", self.amplitude)
        _finite("step_time", self.step_time)
        if self.step_time < 0:
            raise ValueError(f"step_time must be >= 0 s, got {self.step_time!r}")

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return (self.step_time,)

    def level(self, t: ArrayLike, left: bool = False) -> NDArray[np.float64]:
        """Level at ``t`` (the left limit if ``left``), m."""
        t = np.asarray(t, dtype=float)
        on = t > self.step_time if left else t >= self.step_time
        return np.where(on, self.amplitude, 0.0)


@dataclass(frozen=True)
class BumpTrack:
    """An isolated raised-cosine bump (``height > 0``) or dip (``height < 0``).

    ``z(x) = height (1 - cos(2 pi (x - start) / length)) / 2`` for ``start <= x <=
    start + length``, else 0; at ``speed`` m/s.

    Parameters
    ----------
    height : float
        Peak level, m (negative for a dip).
    length : float
        Length along the track, m.
    speed : float
        Vehicle speed, m/s.
    start : float
        Distance to the start of the bump, m.

    Examples
    --------
    A 10 mm bump 2 m long, 2 m ahead, at 20 m/s: its crest is under the wheel at
    (2 + 1) / 20 = 0.15 s.

    >>> from rail_env.tracks import BumpTrack
    >>> bump = BumpTrack(height=0.01, length=2.0, speed=20.0, start=2.0)
    >>> [round(float(z), 6) for z in bump.level([0.05, 0.125, 0.15, 0.25])]
    [0.0, 0.005, 0.01, 0.0]
    """

    height: float = 0.01
    length: float = 2.0
    speed: float = 20.0
    start: float = 2.0
    breakpoints: tuple[float, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        _finite("height", self.height)
        _positive("length", self.length)
        _positive("speed", self.speed)
        _finite("start", self.start)

    def level(self, t: ArrayLike, left: bool = False) -> NDArray[np.float64]:
        x = self.speed * np.asarray(t, dtype=float) - self.start
        inside = (x >= 0.0) & (x <= self.length)
        return np.where(
            inside, 0.5 * self.height * (1.0 - np.cos(2.0 * np.pi * x / self.length)), 0.0
        )


class ProfileTrack:
    """A profile ``z(x)`` sampled on increasing ``x``, run at ``speed``; linear in between.

    The run starts at the first sample, or ``start`` m past it (:meth:`starting_at`): at
    time ``t`` the wheel is at ``x = distance[0] + start + speed t`` (a measured
    section's chainage may start anywhere). Beyond the last sample the level holds the
    last value; :attr:`duration` is the time the run takes from its start to the last
    sample.

    Parameters
    ----------
    distance : array_like
        Strictly increasing distances, m.
    level : array_like
        Levels, m.
    speed : float
        m/s.

    Examples
    --------
    >>> from rail_env.tracks import ProfileTrack
    >>> track = ProfileTrack([1200.0, 1201.0, 1202.0], [0.004, 0.006, 0.004], speed=2.0)
    >>> track.level([0.0, 0.25, 0.5]).tolist(), track.duration
    ([0.004, 0.005, 0.006], 1.0)
    >>> later = track.starting_at(1.0)  # from chainage 1201 m
    >>> later.level([0.0, 0.25]).tolist(), later.duration
    ([0.006, 0.005], 0.5)
    """

    breakpoints: tuple[float, ...] = ()
    start: float = 0.0  # m past the first sample where the run starts

    def __init__(self, distance: ArrayLike, level: ArrayLike, speed: float, name: str = "") -> None:
        self.distance = np.asarray(distance, dtype=float)
        self.levels = np.asarray(level, dtype=float)
        _positive("speed", speed)
        self.speed = float(speed)
        self.name = name
        if self.distance.ndim != 1 or self.distance.shape != self.levels.shape:
            raise ValueError("distance and level must be 1-D arrays of the same length")
        if self.distance.size < 2:
            raise ValueError("a profile needs at least 2 points")
        if not (np.all(np.isfinite(self.distance)) and np.all(np.isfinite(self.levels))):
            raise ValueError("profile distance and level must be finite")
        steps = np.diff(self.distance)
        if steps.min() <= 0:
            raise ValueError("profile distance must be strictly increasing")
        # Uniform grid (to 1e-9 relative): index arithmetic instead of a search.
        self._uniform = bool(steps.max() - steps.min() <= 1e-9 * steps[0])

    @property
    def length(self) -> float:
        """Length of the profile, m."""
        return float(self.distance[-1] - self.distance[0])

    @property
    def duration(self) -> float:
        """Time to run the profile from its start (the first sample, unless
        :meth:`starting_at` moved it) to its last sample, s."""
        return (self.length - self.start) / self.speed

    def starting_at(self, start: float) -> ProfileTrack:
        """The same profile (its arrays shared, not copied) run from ``start`` m past its
        first sample; ``0 <= start <= length``, else ValueError."""
        if not (is_number(start) and 0.0 <= start <= self.length):
            raise ValueError(
                f"a profile's start must be in [0, {self.length:g}] m (past its first sample, "
                f"chainage {self.distance[0]:g} m; {self.name or 'the profile'} is "
                f"{self.length:g} m long), got {start!r}"
            )
        track = copy.copy(self)
        track.start = float(start)
        return track

    @classmethod
    def from_csv(cls, path: str | Path, speed: float, keep_gradient: bool = True) -> ProfileTrack:
        """Read a measured profile: a CSV with header columns ``distance`` and ``level`` (m).

        ``keep_gradient=False`` (what the envs run) takes off the profile's mean gradient,
        the slope of its least-squares line (:func:`without_gradient`), if it is 0.1 ‰
        or more (:data:`GRADIENT_SAID`; an irregularity's own is less): a line's grade at
        constant speed carries no vertical acceleration, but a bogie starting at rest on
        a track that rises under it rides a start transient (1 % at 20 m/s read a passive
        bogie's a_w 0.229 m/s² as 0.418 on an FRA 4 section). The irregularity and any
        vertical curve stay.

        The names may carry their unit, ``level (m)`` or ``level [m]``: ``mm``, ``cm``
        and ``km`` are converted to metres, another unit (``level (in)``) is an error.
        Other columns are ignored, lines
        starting with ``#`` are comments, and blank lines and a UTF-8 byte-order mark are
        skipped.

        A file is parsed once while it stays unchanged (same file, size and modification
        time): an evaluation runs each profile in one env per controller.

        Raises
        ------
        ValueError
            Naming the file and line of a missing column, a unit other than metres, a
            non-numeric or non-finite value, or a distance that does not increase (one
            that decreases throughout is read in the file's order, with a warning); or a
            file that is not UTF-8 text.
        """
        path = Path(path)
        try:
            stat = path.stat()
        except OSError as exc:
            raise ValueError(f"{path}: cannot open profile file ({exc.strerror})") from exc
        key = (stat.st_ino, stat.st_mtime_ns, stat.st_size)
        read = _read_profile if keep_gradient else _read_profile_without_gradient
        xs, zs = read(str(path), str(path.resolve()), *key)
        return cls(xs, zs, speed, name=str(path))

    def to_csv(self, path: str | Path) -> Path:
        """Write the profile as :meth:`from_csv` reads it: a header ``distance,level``, then
        one row a sample, in metres. The numbers are written to the last digit, so reading
        the file back gives the same arrays.

        The file is written whole or not at all (a temporary file beside it, renamed).

        Examples
        --------
        >>> import tempfile
        >>> from pathlib import Path
        >>> from rail_env.tracks import ProfileTrack
        >>> track = ProfileTrack([0.0, 0.25, 0.5], [0.0, 0.001, -0.0005], speed=30.0)
        >>> folder = tempfile.TemporaryDirectory()
        >>> path = track.to_csv(Path(folder.name) / "section.csv")
        >>> print(path.read_text(), end="")
        distance,level
        0.0,0.0
        0.25,0.001
        0.5,-0.0005
        >>> ProfileTrack.from_csv(path, speed=30.0).levels.tolist()
        [0.0, 0.001, -0.0005]
        >>> folder.cleanup()
        """
        path = Path(path)
        rows = "".join(
            f"{x!r},{z!r}\n"
            for x, z in zip(self.distance.tolist(), self.levels.tolist(), strict=True)
        )
        write_text_atomic(path, "distance,level\n" + rows)
        return path

    def level(self, t: ArrayLike, left: bool = False) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=float)
        if not self._uniform:
            x = self.distance[0] + self.start + self.speed * t
            return np.interp(x, self.distance, self.levels)
        dx = self.distance[1] - self.distance[0]
        flat = _uniform_interp(self.levels, dx, self.speed, t.ravel(), self.start)
        return flat.reshape(t.shape)


@functools.lru_cache(maxsize=16)
def _read_profile(
    shown: str, resolved: str, inode: int, mtime_ns: int, size: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`_parse_profile` of a file, kept while its inode, size and modification time
    stay (a file replaced by a rename, as :meth:`ProfileTrack.to_csv` writes, is another
    inode even within one tick of a coarse file clock). The tracks made from it share
    the arrays, as the envs' tracks of one profile already do: nothing writes to them
    (the envs' :class:`ProfilePool` copies them)."""
    xs, zs = _parse_profile(Path(shown))
    check_levels(xs, zs, shown)  # before the gradient is taken off, the file's own values
    return xs, zs


# A level beyond this, m, is no track's (the highest lines run at 5 km): a corrupt
# value, whose ride runs on to 1e303 m/s² without a non-finite state to stop it.
HIGHEST_LEVEL = 1e4


def check_levels(distance: NDArray[np.float64], level: NDArray[np.float64], name: str) -> None:
    """ValueError naming the first level of profile file ``name`` beyond
    :data:`HIGHEST_LEVEL`, if any."""
    beyond = np.flatnonzero(np.abs(level) > HIGHEST_LEVEL)
    if beyond.size:
        k = int(beyond[0])
        raise ValueError(
            f"{name}: profile level {level[k]:.3g} m at distance "
            f"{distance[k]:g} m is beyond any track's height ({HIGHEST_LEVEL:,.0f} m): a "
            "corrupt value, or another quantity"
        )


# A mean gradient this steep or steeper is taken off, and said: a line's grade (1 ‰
# raised a passive bogie's a_w 2.6 % at 20 m/s, 0.2 ‰ 0.3 %); an irregularity
# record's own trend is far below it (an FRA 4 section of 2 km: 0.0007 ‰).
GRADIENT_SAID = 1e-4


@functools.lru_cache(maxsize=16)
def _read_profile_without_gradient(
    shown: str, resolved: str, inode: int, mtime_ns: int, size: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`_read_profile`'s arrays with the mean gradient taken off
    (:func:`without_gradient`) if it is :data:`GRADIENT_SAID` or more, which is said
    once a file; kept as those are."""
    xs, zs = _read_profile(shown, resolved, inode, mtime_ns, size)
    levels, gradient = without_gradient(xs, zs)
    if abs(gradient) < GRADIENT_SAID:  # an irregularity's own trend: the arrays as read
        return xs, zs
    warn_user(
        f"{shown}: its mean gradient, {1e3 * gradient:.3g} ‰ ({100 * gradient:.3g} %: a "
        "line's grade, most likely), is taken off: at constant speed a grade carries no "
        "vertical acceleration, and the bogie, starting at rest on a track rising under "
        "it, would ride a start transient instead (the irregularity and any vertical "
        "curve are kept)"
    )
    return xs, levels


def without_gradient(
    distance: NDArray[np.float64], level: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """``level`` with its mean gradient taken off, the slope of its least-squares line
    over ``distance``, about the first sample (whose level stays); and that gradient.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import without_gradient
    >>> x = np.array([0.0, 1.0, 2.0, 3.0])
    >>> levels, gradient = without_gradient(x, 0.01 * x + np.array([0.0, 1e-3, -1e-3, 0.0]))
    >>> round(gradient, 6), np.round(levels, 6).tolist()
    (0.0098, [0.0, 0.0012, -0.0006, 0.0006])
    """
    dx = distance - distance.mean()
    gradient = float(np.dot(dx, level - level.mean()) / np.dot(dx, dx))
    if gradient == 0.0:  # a level section: its arrays as read
        return level, 0.0
    return level - gradient * (distance - distance[0]), gradient


# Steeper than this between two samples, a profile is likely not in metres: rail level
# irregularities are millimetres over metres, main-line gradients at most a few per cent
# and the steepest adhesion lines about 13 %.
STEEPEST_PLAUSIBLE_SLOPE = 0.15


def warn_if_steep(track: ProfileTrack, path: str) -> None:
    """Warn if ``track``'s level changes faster than :data:`STEEPEST_PLAUSIBLE_SLOPE`
    between two samples: levels in mm (or distances in km) read in metres, most likely.
    ``path`` names the file in the message."""
    slopes = np.abs(np.diff(track.levels)) / np.diff(track.distance)
    k = int(np.argmax(slopes))
    if slopes[k] > STEEPEST_PLAUSIBLE_SLOPE:
        rise = track.levels[k + 1] - track.levels[k]
        warn_user(
            f"track profile {path}: the level changes by {rise:+.4g} m over "
            f"{track.distance[k + 1] - track.distance[k]:.4g} m at distance "
            f"{track.distance[k]:.6g} m, a slope of {slopes[k]:.3g}; rail level "
            "irregularities are millimetres over metres: are the levels in mm (or the "
            "distances in km)? Name the unit in the header, 'level [mm]' or 'distance [km]', "
            "and the column is read in m (ignore this for a deliberate step, such as the "
            "paper's unit step)",
            UnitWarning,
        )


def _parse_profile(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distance and level columns of a profile CSV (:func:`rail_env.records.read_columns`:
    ``#`` comments, a byte-order mark, units in the header); ValueError naming file and
    line. A distance that decreases throughout (chainage counted down, as a recording
    car running towards lower chainage writes it) is read as the distance run from the
    first row, in the file's order, with a warning."""
    wanted = {"distance": "m", "level": "m"}
    try:
        columns = read_columns(path, wanted, "profile", "distance")
    except NotIncreasing:
        columns = read_columns(path, wanted, "profile")  # counted down, perhaps
        distance = columns["distance"]
        steps = np.diff(distance)
        if not (steps < 0).all():  # neither way throughout
            if steps[0] < 0:  # counted down, then not: say where it stops
                back = int(np.argmax(steps >= 0))
                raise ValueError(
                    f"{path}: its distance decreases from {distance[0]:g} m (chainage counted "
                    f"down, which is read), but not throughout: {distance[back + 1]:g} m "
                    f"follows {distance[back]:g} m (data row {back + 2})"
                ) from None
            raise  # the line where it first fails to increase
        warn_user(
            f"{path}: its distance decreases throughout ({distance[0]:g} m down to "
            f"{distance[-1]:g} m: chainage counted down, as a recording car running the "
            "other way writes it); the profile is run in the file's order, its distance "
            "counted from the first row"
        )
        return distance[0] - distance, columns["level"]
    return columns["distance"], columns["level"]


@numba.njit(cache=True, inline="always")
def _profile_level(
    levels: NDArray[np.float64], dx: float, speed: float, t: float, start: float
) -> float:
    """Level of a profile sampled every ``dx`` at ``start + speed t`` past its first
    sample, linear in between, holding the end values beyond the grid."""
    pos = min(max((start + speed * t) / dx, 0.0), levels.size - 1.0)
    i = min(int(pos), levels.size - 2)
    frac = pos - i
    return levels[i] * (1.0 - frac) + levels[i + 1] * frac


@numba.njit(cache=True)
def _uniform_interp(
    levels: NDArray[np.float64], dx: float, speed: float, t: NDArray[np.float64], start: float
) -> NDArray[np.float64]:
    out = np.empty(t.size)
    for k in range(t.size):
        out[k] = _profile_level(levels, dx, speed, t[k], start)
    return out


class RandomTrack(ProfileTrack):
    """Random irregularity of a spectrum, synthesised for ``duration`` s at ``speed``.

    Parameters
    ----------
    spectrum : str
        One of :data:`SPECTRA`.
    speed : float
        m/s.
    duration : float
        s of track to synthesise (the level holds beyond, unless ``ahead`` covers it).
    rng : numpy.random.Generator
    dx : float, optional
        Spacing, m. Default: a twentieth of the shortest wavelength (linear
        interpolation then keeps the shortest wave's amplitude within 1 %).
    ahead : float, optional
        m beyond ``speed * duration`` that must be track too (what a preview reads
        ahead at the run's end). The synthesised profile is periodic, so it repeats
        there: the same random process, with nothing drawn. Default 0.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import RandomTrack
    >>> track = RandomTrack("fra4", speed=30.0, duration=10.0, rng=np.random.default_rng(1))
    >>> track.level(np.array([0.0, 5.0])).shape
    (2,)
    """

    @staticmethod
    def default_dx(spectrum: str) -> float:
        """The profile's spacing, m, unless given: a twentieth of the shortest wavelength."""
        return wavelength_band(spectrum)[0] / 20.0

    @classmethod
    def check_size(cls, spectrum: str, speed: float, duration: float) -> None:
        """Raise ValueError now if a track of ``duration`` s at ``speed`` would have too many
        points to synthesise (more than :data:`MAX_PROFILE_POINTS`)."""
        dx = cls.default_dx(spectrum)
        _profile_points(speed * duration, dx, wavelength_band(spectrum)[1])

    def __init__(
        self,
        spectrum: str,
        speed: float,
        duration: float,
        rng: np.random.Generator,
        dx: float | None = None,
        ahead: float = 0.0,
    ) -> None:
        _positive("speed", speed)
        _positive("duration", duration)
        if not (math.isfinite(ahead) and ahead >= 0):
            raise ValueError(f"ahead must be a finite distance >= 0 m, got {ahead!r}")
        x, z = random_profile(spectrum, speed * duration, dx or self.default_dx(spectrum), rng)
        reach, step = speed * duration + ahead, x[1] - x[0]
        if ahead > 0 and reach > x[-1]:
            # Period len(x) * dx: sample len(x) is sample 0 again. Only with ``ahead``,
            # so a run without one keeps its track to the last bit.
            n_points = math.ceil(reach / step) + 2
            z = z[np.arange(n_points) % z.size]
            x = np.arange(n_points, dtype=np.float64) * step
        # Start from the level track: the profile is shifted to start at zero. The grid
        # is np.arange(n) * dx and the levels finite by construction, so ProfileTrack's
        # checks of a file's samples are skipped (a fifth of a 4096-env reset).
        self.distance, self.levels = x, z - z[0]
        self.speed, self.name, self._uniform = float(speed), spectrum, True
        self.spectrum = spectrum


Track = StepTrack | BumpTrack | ProfileTrack  # what an episode runs on (RandomTrack included)


# -- many tracks sampled in one compiled call (the envs' refill of track samples) ------
GENERIC, STEP, BUMP, UNIFORM_PROFILE = 0, 1, 2, 3  # sampling kinds


def sampling_code(track: object) -> tuple[int, NDArray[np.float64], NDArray[np.float64] | None]:
    """How :func:`sample_tracks` samples ``track``: ``(kind, parameters (4,), profile)``,
    the profile (levels, m) for UNIFORM_PROFILE and None for the other kinds.

    Steps, bumps and profiles on a uniform grid (random tracks) have a compiled kind;
    any other track (a non-uniform measured profile, a user's class) is ``GENERIC``
    and is sampled through its own ``level``.
    """
    params = np.zeros(4)
    if type(track) is StepTrack:
        params[:2] = track.step_time, track.amplitude
        return STEP, params, None
    if type(track) is BumpTrack:
        params[:] = track.height, track.length, track.speed, track.start
        return BUMP, params, None
    uniform = getattr(track, "_uniform", False)
    if isinstance(track, ProfileTrack) and type(track).level is ProfileTrack.level and uniform:
        params[:3] = track.distance[1] - track.distance[0], track.speed, track.start
        return UNIFORM_PROFILE, params, np.ascontiguousarray(track.levels)
    return GENERIC, params, None


class ProfilePool:
    """The profiles of ``num_tracks`` tracks in one array, as :func:`sample_tracks` takes
    them (a list of arrays would need a numba typed List, which compiles for over a
    second in every new process).

    Track ``i``'s levels are ``data[start[i] : start[i] + size[i]]`` (size 0: no
    profile). A profile that fits its slot is copied in; one that does not, or a slot
    shared with other tracks, waits for :meth:`arrays` to lay out every slot anew. A
    profile several tracks hold (a measured one, read once) is stored once; a slot keeps
    its room, so a batch of random tracks of one length is packed once.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.tracks import ProfilePool
    >>> pool = ProfilePool(2)
    >>> pool.set(0, np.array([0.0, 1.0, 2.0]))
    >>> data, start, size = pool.arrays()
    >>> data[start[0] : start[0] + size[0]].tolist(), int(size[1])
    ([0.0, 1.0, 2.0], 0)
    """

    def __init__(self, num_tracks: int) -> None:
        self.data = np.zeros(0)
        self.start = np.zeros(num_tracks, dtype=np.int64)
        self.size = np.zeros(num_tracks, dtype=np.int64)
        self._room = np.zeros(num_tracks, dtype=np.int64)  # of a slot of its own; 0 if shared
        self._held: list[NDArray[np.float64] | None] = [None] * num_tracks
        self._stale = False

    def set(self, i: int, levels: NDArray[np.float64] | None) -> None:
        """Track ``i``'s profile: uniformly spaced levels, m, or None."""
        if levels is self._held[i]:
            return
        self._held[i] = levels
        if levels is None:
            self.size[i] = 0
        elif not self._stale and levels.size <= self._room[i]:
            self.data[self.start[i] : self.start[i] + levels.size] = levels
            self.size[i] = levels.size
        else:
            self._stale = True

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
        """``(data, start, size)``, laid out anew first if a profile is waiting."""
        if self._stale:
            self._pack()
        return self.data, self.start, self.size

    def _pack(self) -> None:
        holders: dict[int, tuple[NDArray[np.float64], list[int]]] = {}
        for i, levels in enumerate(self._held):
            if levels is not None:
                holders.setdefault(id(levels), (levels, []))[1].append(i)
        shared = [(levels, slots) for levels, slots in holders.values() if len(slots) > 1]
        size = np.array([0 if lv is None else lv.size for lv in self._held], dtype=np.int64)
        room = np.maximum(self._room, size)
        for _, slots in shared:
            room[slots] = 0
        start = np.cumsum(room) - room
        end = int(room.sum())  # the shared profiles follow the slots' own room
        for levels, slots in shared:
            start[slots] = end
            end += levels.size
        data = np.zeros(end)
        for levels, slots in holders.values():
            data[start[slots[0]] : start[slots[0]] + levels.size] = levels
        self.data, self.start, self.size, self._room = data, start, size, room
        self._stale = False


@numba.njit(cache=True)
def sample_tracks(
    out: NDArray[np.float64],
    rows: NDArray[np.intp],
    t0: NDArray[np.floating[Any]],
    offsets: NDArray[np.float64],
    kinds: NDArray[np.int64],
    params: NDArray[np.float64],
    pool: NDArray[np.float64],
    pool_start: NDArray[np.int64],
    pool_size: NDArray[np.int64],
) -> None:
    """``out[s, i, k]`` = level of track ``i = rows[r]`` at ``t0[r] + offsets[s, k]``, m.

    Track ``i`` is described by ``kinds[i]`` and ``params[i]`` (from
    :func:`sampling_code`) and its profile, ``pool[pool_start[i]:][:pool_size[i]]`` (a
    :class:`ProfilePool`'s arrays); GENERIC rows are left as they are. The same
    arithmetic as the classes' ``level``.
    """
    n_s, n_k = offsets.shape
    for r in range(rows.size):
        i = rows[r]
        kind, p = kinds[i], params[i]
        profile = pool[pool_start[i] : pool_start[i] + pool_size[i]]
        if kind == GENERIC:
            continue
        for s in range(n_s):
            for k in range(n_k):
                t = t0[r] + offsets[s, k]
                if kind == STEP:
                    value = p[1] if t >= p[0] else 0.0
                elif kind == BUMP:
                    x = p[2] * t - p[3]
                    value = 0.0
                    if x >= 0.0 and x <= p[1]:
                        value = 0.5 * p[0] * (1.0 - np.cos(2.0 * np.pi * x / p[1]))
                else:
                    value = _profile_level(profile, p[0], p[1], t, p[2])
                out[s, i, k] = value


def _finite(name: str, value: float) -> None:
    if not is_number(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def main(argv: list[str] | None = None) -> Path:
    """``python -m rail_env.tracks SPECTRUM --out section.csv``: a random profile of a
    spectrum, written as the CSV that ``evaluate.py --profile`` and ``train.py
    --track`` read (and other simulators can take)."""
    import argparse

    from rail_env.files import escape_unencodable_output

    parser = argparse.ArgumentParser(
        prog="python -m rail_env.tracks",
        description="Write a random vertical track profile of an FRA class or a German "
        "spectrum (the envs' synthesis: random_profile) as a CSV, distance and level in m.",
    )
    parser.add_argument("spectrum", choices=SPECTRA, help="the spectrum")
    parser.add_argument("--out", type=Path, required=True, help="the CSV to write")
    parser.add_argument(
        "--length",
        type=float,
        default=2000.0,
        help="m (default 2000; FRA's wavelengths reach 305 m, the German 150 m)",
    )
    parser.add_argument(
        "--spacing", type=float, default=0.25, help="between samples, m (default 0.25)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the random phases' seed (default 0)")
    args = parser.parse_args(argv)
    shortest, longest = wavelength_band(args.spectrum)
    if not (math.isfinite(args.length) and args.length >= longest):
        parser.error(
            f"--length must be at least the spectrum's longest wavelength, {longest:g} m, "
            f"got {args.length:g}"
        )
    try:
        x, z = random_profile(
            args.spectrum, args.length, args.spacing, np.random.default_rng(args.seed)
        )
        path = ProfileTrack(x, z, speed=1.0).to_csv(args.out)
    except ValueError as exc:
        parser.error(str(exc).replace("dx must be", "--spacing must be"))  # its name here
    except OSError as exc:
        parser.error(f"cannot write {args.out}: {exc.strerror or exc}")
    escape_unencodable_output()
    rms = float(np.sqrt(np.mean(z**2)))
    print(
        f"wrote {path}: {x.size * args.spacing:g} m of {args.spectrum} every "
        f"{args.spacing:g} m (seed {args.seed}; wavelengths {shortest:g}-{longest:g} m), "
        f"RMS level {1000 * rms:.3g} mm"
    )
    return path


if __name__ == "__main__":
    from rail_env.files import run_command

    run_command(main)
