"""The passive bogie's ride on random tracks against the linear theory of random
vibration: the weighted RMS coach acceleration, and the RMS strokes and wheel load, are
integrals of the track's PSD at speed (REFERENCE §3) times the bogie's frequency response
(equations (1)-(3)) and the weighting's (REFERENCE §2), all written out here. One check
of the whole chain the results stand on: track synthesis, its speed, the dynamics, the
weighting and the metrics."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
from conftest import K3, M1, M2, M3, reference_matrices
from scipy.integrate import quad

import rail_env  # noqa: F401
from agents import PassiveController
from agents.rollout import run_episodes

FRA_A = {"fra3": 4.92e-8, "fra4": 2.75e-8, "fra5": 1.57e-8}  # m³, REFERENCE §3
GERMAN_AV = {"german-low": 4.032e-7, "german-high": 1.080e-6}  # m² rad/m


def track_psd(spectrum: str, n: np.ndarray | float) -> np.ndarray | float:
    """One-sided spatial PSD of the track level, m²/(cycle/m), REFERENCE §3."""
    if spectrum in FRA_A:
        o1, o2 = 0.0233, 0.131
        return FRA_A[spectrum] * o2**2 * (n**2 + o1**2) / (n**4 * (n**2 + o2**2))
    omega = 2 * np.pi * n
    oc, orr = 0.8246, 0.0206
    return 2 * np.pi * GERMAN_AV[spectrum] * oc**2 / ((omega**2 + orr**2) * (omega**2 + oc**2))


def wavelengths(spectrum: str) -> tuple[float, float]:
    return (1.524, 304.8) if spectrum in FRA_A else (3.0, 150.0)


def wk(f: float) -> complex:
    """ISO 2631-1 Wk, the product of REFERENCE §2's four filters."""
    s, w = 2j * np.pi * f, lambda fr: 2 * np.pi * fr
    band = s**2 / (s**2 + np.sqrt(2) * w(0.4) * s + w(0.4) ** 2)
    band /= 1 + np.sqrt(2) * s / w(100) + s**2 / w(100) ** 2
    transition = (1 + s / w(12.5)) / (1 + s / (0.63 * w(12.5)) + s**2 / w(12.5) ** 2)
    step = (w(2.37) / w(3.35)) ** 2 * (1 + s / (0.91 * w(2.37)) + s**2 / w(2.37) ** 2)
    step /= 1 + s / (0.91 * w(3.35)) + s**2 / w(3.35) ** 2
    return band * transition * step


def sperling_b(f: float) -> float:
    """Sperling's B(f), REFERENCE §2."""
    return 0.588 * np.sqrt(
        (1.911 * f**2 + (0.25 * f**2) ** 2)
        / ((1 - 0.277 * f**2) ** 2 + (1.563 * f - 0.0368 * f**3) ** 2)
    )


def per_level(f: float) -> np.ndarray:
    """Coach acceleration, secondary and primary strokes and the dynamic wheel load over
    the static one, per unit track level at f Hz, from equations (1)-(3)."""
    a, b = reference_matrices()
    state = np.linalg.solve(2j * np.pi * f * np.eye(6) - a, b)
    wheel_load = K3 * (1 - state[2]) / (9.81 * (M1 + M2 + M3))
    return np.array([(a @ state)[3], state[0] - state[1], state[1] - state[2], wheel_load])


def band_integral(integrand, lo: float, hi: float) -> float:
    edges = np.geomspace(lo, hi, 41)  # the integrand's peaks are narrow: many pieces
    return sum(quad(integrand, x0, x1, limit=200)[0] for x0, x1 in itertools.pairwise(edges))


def predicted(spectrum: str, speed: float) -> tuple[float, float]:
    """Steady-state Wk-weighted RMS coach acceleration (m/s²) and Sperling Wz of the
    passive bogie at ``speed`` m/s: S_t(f) = G(f / v) / v."""
    shortest, longest = wavelengths(spectrum)

    def level_psd(f: float) -> float:
        return track_psd(spectrum, f / speed) / speed

    def accel_psd(f: float) -> float:
        return abs(per_level(f)[0]) ** 2 * level_psd(f)

    a_w = band_integral(lambda f: abs(wk(f)) ** 2 * accel_psd(f), speed / longest, speed / shortest)
    # Sperling's band is 0.5-30 Hz, in cm/s²
    lo, hi = max(0.5, speed / longest), min(30.0, speed / shortest)
    wz = band_integral(lambda f: 1e4 * sperling_b(f) ** 2 * accel_psd(f), lo, hi) ** (1 / 6.67)
    return float(np.sqrt(a_w)), float(wz)


def predicted_rms(spectrum: str, speed: float) -> np.ndarray:
    """Steady-state RMS secondary and primary strokes (m) and dynamic wheel load over the
    static one, of the passive bogie at ``speed`` m/s."""
    shortest, longest = wavelengths(spectrum)
    return np.array(
        [
            np.sqrt(
                band_integral(
                    lambda f, i=i: (
                        abs(per_level(f)[i]) ** 2 * track_psd(spectrum, f / speed) / speed
                    ),
                    speed / longest,
                    speed / shortest,
                )
            )
            for i in (1, 2, 3)
        ]
    )


def passive_rides(placement: str, spectrum: str, speed: float, seconds: float):
    kw = {
        "placement": placement,
        "track": "random",
        "spectrum": spectrum,
        "speed": speed,
        "episode_seconds": seconds,
    }
    env = gym.make("QuarterBogie-v0", **kw)
    return run_episodes(PassiveController.from_env(env), kw, list(range(1000, 1032)))


@pytest.mark.parametrize(
    ("placement", "spectrum", "speed"),
    [("secondary", "fra4", 30.0), ("primary", "german-low", 25.0), ("both", "fra5", 40.0)],
)
def test_the_passive_ride_on_random_tracks_is_the_spectral_prediction(placement, spectrum, speed):
    """32 one-minute rides with the actuators idle. The track's lines are whole cycles of
    the ride, so each ride's mean square is the sum over its lines (0.3 % apart between
    seeds); they start at rest, which takes 0.2-0.3 % off a minute's a_w (measured)."""
    rides = passive_rides(placement, spectrum, speed, 60.0)
    a_w, wz = predicted(spectrum, speed)
    assert np.sqrt(np.mean(rides.weighted_rms_accel() ** 2)) == pytest.approx(a_w, rel=0.01)
    assert np.mean(rides.sperling()) == pytest.approx(wz, rel=0.01)
    # sampled at the control instants: a sampled mean square is unbiased, aliased or not
    strokes, wheel_load = rides.strokes(), rides.wheel_load_changes()
    measured = np.sqrt(
        [np.mean(strokes[..., 0] ** 2), np.mean(strokes[..., 1] ** 2), np.mean(wheel_load**2)]
    )
    np.testing.assert_allclose(measured, predicted_rms(spectrum, speed), rtol=0.01)


def test_a_ten_second_ride_from_rest_reads_its_a_w_at_most_2_percent_low():
    """The envs' default episode: the start at rest takes 0.5-0.9 % off a_w (measured on
    the three tracks above), the figure the README's results are read with."""
    a_w, _ = predicted("fra4", 30.0)
    rides = passive_rides("secondary", "fra4", 30.0, 10.0)
    assert 0.98 * a_w < np.sqrt(np.mean(rides.weighted_rms_accel() ** 2)) < a_w
