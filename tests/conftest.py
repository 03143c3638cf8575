"""Shared test helpers: independent references computed with SciPy, not with rail_env,
and the env's open-loop ride to hold against them; and a command line's ``main`` run in
this process."""

from __future__ import annotations

import itertools
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from scipy.linalg import expm

# Paper Table I, typed again here so the tests do not read the code's defaults.
M1, M2, M3 = 8000.0, 653.75, 1500.0
K1, C1, K2, C2, K3 = 5.8e6, 120e3, 7e6, 40e3, 100e6


def reference_matrices(m1: float = M1) -> tuple[np.ndarray, np.ndarray]:
    """A and b of equations (1)-(3), written out term by term from the paper (``m1``: the
    coach mass, to check a changed bogie)."""
    a = np.zeros((6, 6))
    a[0, 3] = a[1, 4] = a[2, 5] = 1.0
    # (1) m1 u1'' = -c1 (u1' - u2') - k1 (u1 - u2)
    a[3, [0, 1, 3, 4]] = [-K1 / m1, K1 / m1, -C1 / m1, C1 / m1]
    # (2) m2 u2'' = -c1 (u2' - u1') - c2 (u2' - u3') - k1 (u2 - u1) - k2 (u2 - u3)
    a[4, [0, 1, 2, 3, 4, 5]] = [
        K1 / M2,
        -(K1 + K2) / M2,
        K2 / M2,
        C1 / M2,
        -(C1 + C2) / M2,
        C2 / M2,
    ]
    # (3) m3 u3'' = -c2 (u3' - u2') - k2 (u3 - u2) - k3 (u3 - t)
    a[5, [1, 2, 4, 5]] = [K2 / M3, -(K2 + K3) / M3, C2 / M3, -C2 / M3]
    b = np.zeros(6)
    b[5] = K3 / M3
    return a, b


def exact_step_response(
    times: np.ndarray, amplitude: float = 1.0, delay: float = 0.0, m1: float = M1
) -> np.ndarray:
    """Exact passive response x(t) to a track step, by the matrix exponential."""
    a, b = reference_matrices(m1)
    out = np.zeros((len(times), 6))
    for i, t in enumerate(times):
        tau = t - delay
        if tau > 0:
            out[i] = amplitude * np.linalg.solve(a, (expm(a * tau) - np.eye(6)) @ b)
    return out


def bogie_rates(y: Any, f_s: float, f_p: float, level: float) -> list[float]:
    """Equations (1)-(3) with a secondary force ``f_s`` (+ on the coach, - on the frame)
    and a primary one ``f_p`` (+ on the frame, - on the wheelset), written out here."""
    u1, u2, u3, v1, v2, v3 = y
    a1 = (-C1 * (v1 - v2) - K1 * (u1 - u2) + f_s) / M1
    a2 = (-C1 * (v2 - v1) - C2 * (v2 - v3) - K1 * (u2 - u1) - K2 * (u2 - u3) - f_s + f_p) / M2
    a3 = (-C2 * (v3 - v2) - K2 * (u3 - u2) - K3 * (u3 - level) - f_p) / M3
    return [v1, v2, v3, a1, a2, a3]


# Lin & Kanellakopoulos's car-scale servo (REFERENCE §4), typed again here.
CAR_ALPHA, CAR_BETA, CAR_GAMMA, CAR_AREA = 4.515e13, 1.0, 1.545e9, 3.35e-4
SUPPLY_PRESSURE, SPOOL_TAU, NO_LOAD_VELOCITY = 10.3425e6, 1 / 30, 0.3


@dataclass(frozen=True)
class Servo:
    """The servo's equations, written out from REFERENCE §4 with the car's values scaled
    to ``f_max`` (piston area and oil volume ×s, s = F_max / (P_s A_car))."""

    f_max: float = 12e3
    ps: float = SUPPLY_PRESSURE
    tau: float = SPOOL_TAU
    no_load_velocity: float = NO_LOAD_VELOCITY

    @property
    def scale(self) -> float:
        return self.f_max / (self.ps * CAR_AREA)

    @property
    def area(self) -> float:
        return CAR_AREA * self.scale

    @property
    def alpha(self) -> float:
        return CAR_ALPHA / self.scale

    @property
    def spool_max(self) -> float:  # the spool's travel, from the no-load velocity
        return self.alpha * self.area * self.no_load_velocity / (CAR_GAMMA * np.sqrt(self.ps))

    def valve_flow(self, spool: float, pressure: float) -> float:
        """Q = C_d w x_v sqrt((P_s - sgn(x_v) P_L) / rho), m³/s: gamma / alpha of it."""
        head = max(self.ps - np.sign(spool) * pressure, 0.0)
        return CAR_GAMMA * spool * float(np.sqrt(head)) / self.alpha

    def rates(
        self, spool: float, pressure: float, command: float, stroke_rate: float
    ) -> tuple[float, float]:
        """The rates of x_v and P_L."""
        spool_rate = (command * self.spool_max - spool) / self.tau
        flow = self.alpha * self.valve_flow(spool, pressure)
        return spool_rate, -CAR_BETA * pressure - self.alpha * self.area * stroke_rate + flow


def open_loop_ride(
    actuator: str,
    commands: np.ndarray,
    amplitude: float,
    step_time: float,
    dt: float = 0.01,
    **env_kwargs: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Both actuators' states and forces over ``commands`` (one row a control step),
    from the env's ``info``, on a track step; ``env_kwargs`` for the env's others."""
    import gymnasium as gym

    import rail_env  # noqa: F401

    env = gym.make(
        "QuarterBogie-v0", placement="both", actuator=actuator, track="step",
        step_amplitude=amplitude, step_time=step_time, episode_seconds=len(commands) * dt,
        dt=dt, **env_kwargs,
    )  # fmt: skip
    env.reset(seed=0)
    infos = [env.step(c)[4] for c in commands]
    return np.array([i["state"] for i in infos]), np.array([i["force"] for i in infos])


def solved_ride(
    rates: Callable[..., Any],
    n_states: int,
    commands: np.ndarray,
    amplitude: float,
    step_time: float,
    atol: Any,
    dt: float = 0.01,
) -> np.ndarray:
    """The same ride by SciPy's DOP853 at rtol 1e-12: ``rates(t, y, command, level)``
    over each control step with its command held, split at the step of the track."""
    from scipy.integrate import solve_ivp

    y, out = np.zeros(n_states), []
    for k, command in enumerate(commands.astype(float)):  # the env's float32 commands
        t0, t1 = k * dt, (k + 1) * dt
        edges = [t0, *([step_time] if t0 < step_time < t1 else []), t1]
        for a, b in itertools.pairwise(edges):
            level = amplitude if a >= step_time else 0.0
            y = solve_ivp(
                rates, (a, b), y, "DOP853", rtol=1e-12, atol=atol, args=(command, level)
            ).y[:, -1]
        out.append(y.copy())
    return np.array(out)


def assert_within(got: np.ndarray, expected: np.ndarray, fraction: float) -> None:
    """Each column of ``got`` within ``fraction`` of ``expected``'s range of it."""
    assert np.all(np.abs(got - expected) <= fraction * np.ptp(expected, axis=0))


@pytest.fixture
def ctrl_c_raises() -> Iterator[None]:
    """Python's own SIGINT handler (a KeyboardInterrupt) for the test, as an interactive
    run has it, even when the suite was started with SIGINT ignored (``make test &`` from
    a script: a shell's background job ignores it, and Python then leaves it so)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


def call_main(capsys: Any, main: Callable[[list[str]], Any], *argv: str) -> CliResult:
    """Run a command line's ``main(argv)`` here, as ``python script.py *argv`` would run it:
    its exit status (argparse's, or 0 when it returns) and what it printed. A traceback
    (an exception the script does not turn into a message) fails the calling test. Each
    new interpreter costs seconds of imports, so only one call per command line in the
    suite runs in a process of its own."""
    capsys.readouterr()
    message = ""
    try:
        main(list(argv))
        code = 0
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else int(stop.code is not None)
        if stop.code is not None and not isinstance(stop.code, int):
            message = f"{stop.code}\n"  # what the interpreter prints for SystemExit("...")
    out, err = capsys.readouterr()
    return CliResult(code, out, err + message)


def read_only_tempfile() -> Any:
    """``tempfile`` as ``rail_env.files`` sees it on a read-only disk: its
    ``TemporaryFile`` (the writability check) fails with EROFS. Only that module's view:
    Numba's cache checks its own folders with the real ``TemporaryFile``."""
    import errno
    import os
    import tempfile

    class ReadOnly:
        def __getattr__(self, name: str) -> Any:
            return getattr(tempfile, name)

        @staticmethod
        def TemporaryFile(*args: Any, **kwargs: Any) -> Any:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    return ReadOnly()


def assert_acts_as_sb3(
    agent: Any, model: Any, stats: Any, env_kwargs: dict, steps: int = 30
) -> Any:
    """``agent``'s actions over ``steps`` steps of one ride equal SB3's own: ``model``'s
    ``predict`` of the observation normalised by ``VecNormalize.load(stats)``'s
    ``normalize_obs``. The last observation is returned."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    dummy = DummyVecEnv([lambda: gym.make("QuarterBogie-v0", **env_kwargs)])
    reference = VecNormalize.load(str(stats), dummy)
    env = gym.make("QuarterBogie-v0", **env_kwargs)
    obs, _ = env.reset(seed=3)
    for _ in range(steps):
        action, _ = agent.predict(obs)
        expected, _ = model.predict(reference.normalize_obs(obs[None]), deterministic=True)
        np.testing.assert_allclose(action, np.clip(expected[0], -1, 1), rtol=1e-6, atol=1e-7)
        obs, *_ = env.step(action)
    return obs
