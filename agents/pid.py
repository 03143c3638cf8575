"""The paper's proposal: a PID loop per actuator, on measured absolute accelerations."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import LoopController, gain_array, gain_number
from rail_env.envs.core import EnvConfig, ObservationLayout
from rail_env.params import is_number

# Signal each loop regulates to zero, by the suspension its actuator acts across.
LOOP_SIGNALS = {"secondary": "coach_accel", "primary": "frame_accel"}
GAIN_NAMES = ("kp", "ki", "kd")
# Untuned fallback: a skyhook-like integral term and a little proportional action.
FALLBACK = {
    "secondary": {"kp": 2e3, "ki": 2e4, "kd": 0.0},
    "primary": {"kp": 200.0, "ki": 2e3, "kd": 0.0},
}


class PIDController(LoopController):
    """Discrete PID per actuator, with filtered derivative, anti-windup and saturation.

    **What each loop regulates.** The secondary actuator's loop drives the *coach
    absolute acceleration* (an accelerometer on the body) to zero; the primary
    actuator's loop drives the *bogie-frame absolute acceleration* to zero (the frame
    is what shakes the coach through the secondary suspension, and it is collocated
    with that actuator). With the error ``e = -a``::

        F = kp e + ki I + kd D,      I = integral of e (leaky),  D = filtered de/dt

    so the integral term is a force against the absolute *velocity* (skyhook damping)
    and the proportional term one against the acceleration (added mass). The loop does
    not hold the coach's absolute *position*: on a random track that wanders by metres,
    doing so would drive the suspension into its bump stops. The integral leaks with
    a 2 s time constant so that a sensor offset cannot wind it up, and it stops
    integrating while the output saturates in the same direction (anti-windup). The
    derivative is filtered by a first-order lag of ``derivative_filter`` s. The force is
    divided by the actuator's force limit and saturated to [-1, 1], then, if
    ``output_filter`` is given, passed through a first-order low-pass of that time
    constant (a roll-off, as practical PIDs have; tuned for the ideal actuator, it made
    the secondary PID's cost 6 % lower on its tuning tracks). For the lag and hydraulic
    actuators, which are such filters themselves, the command is the force set-point /
    spool opening, so the loop is tuned with the actuator in it.

    Parameters
    ----------
    config, layout
        The env (use :meth:`from_env`).
    gains : dict or array_like, optional
        ``{"secondary": {"kp": N/(m/s²), "ki": N/(m/s), "kd": N/(m/s³)}, ...}`` per loop, or
        an array of shape ``(n_loops, 3)``. Default: the tuned gains shipped for the
        placement and actuator.
    derivative_filter : float
        Time constant of the derivative's low-pass, s (default 2 control periods).
    integral_leak : float
        Time constant of the integral's leak, s.
    force_loop_gain : float or dict, optional
        Hydraulic actuator only: gain of the inner force loop (see
        :meth:`Controller.command_for`), one for all loops or ``{loop: gain}``;
        default the tuned value, else 3.
    output_filter : float, optional
        Time constant of the force demand's low-pass, s, for every loop; default the
        tuned value (``output_filter`` in the gains), else none.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import PIDController
    >>> env = gym.make("QuarterBogie-v0")
    >>> pid = PIDController.from_env(env, gains={"secondary": {"kp": 0, "ki": 1e4, "kd": 0}})
    >>> obs, _ = env.reset(seed=0)
    >>> pid.predict(obs)[0].shape
    (1,)
    """

    name = "pid"
    loop_signals = LOOP_SIGNALS
    fallback = FALLBACK
    extra_settings = ("output_filter",)

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        gains: dict[str, dict[str, float]] | ArrayLike | None = None,
        derivative_filter: float | None = None,
        integral_leak: float = 2.0,
        force_loop_gain: float | dict[str, float] | None = None,
        output_filter: float | None = None,
    ) -> None:
        super().__init__(config, layout, gains, force_loop_gain)
        self.dt = config.dt
        self.derivative_filter = 2.0 * config.dt if derivative_filter is None else derivative_filter
        if not (self.derivative_filter > 0 and integral_leak > 0):
            raise ValueError("derivative_filter and integral_leak must be > 0 s")
        self.leak = math.exp(-self.dt / integral_leak)
        if output_filter is None:  # the tuned gains' own, if they hold one
            output_filter = self._given_settings.get("output_filter")
        if output_filter is not None and not (is_number(output_filter) and output_filter > 0):
            raise ValueError(
                f"output_filter must be a time constant > 0 s (or None: no filter), "
                f"got {output_filter!r}"
            )
        self.output_filter = None if output_filter is None else float(output_filter)
        # the low-pass over one control period, the demand held through it
        self._keep = 0.0 if output_filter is None else math.exp(-self.dt / output_filter)

    def _check_gains(self, gains: Any) -> NDArray[np.float64]:
        if isinstance(gains, dict):
            missing = [loop for loop in self.loops if loop not in gains]
            if missing:
                raise ValueError(
                    f"PID gains for placement {self.config.placement!r} need loops "
                    f"{list(self.loops)}; missing {missing}"
                )
            for loop in self.loops:
                given = gains[loop]
                if not isinstance(given, Mapping):
                    raise ValueError(
                        f"PID loop {loop!r} needs the gains {list(GAIN_NAMES)} as a mapping "
                        f"({{'kp': ..., 'ki': ..., 'kd': ...}}), got {given!r}"
                    )
                extra = sorted(set(map(str, given)) - set(GAIN_NAMES))
                if extra:
                    raise ValueError(
                        f"PID loop {loop!r} takes the gains {list(GAIN_NAMES)}; unknown {extra}"
                    )
                missing = [g for g in GAIN_NAMES if g not in given]
                if missing:
                    raise ValueError(
                        f"PID loop {loop!r} needs the gains {list(GAIN_NAMES)}; missing {missing}"
                    )
            arr = np.array(
                [
                    [
                        gain_number(
                            gains[loop][g], f"PID gain {g} of loop {loop!r} must be a number"
                        )
                        for g in GAIN_NAMES
                    ]
                    for loop in self.loops
                ]
            )
        else:
            arr = gain_array(gains, "PID gains must be numbers")
            if arr.shape != (len(self.loops), 3):
                raise ValueError(
                    f"PID gains for placement {self.config.placement!r} must have shape "
                    f"({len(self.loops)}, 3) = loops {list(self.loops)} x (kp, ki, kd), "
                    f"got shape {arr.shape}"
                )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"PID gains must be finite, got {arr.tolist()}")
        return arr

    def gains_dict(self) -> dict[str, Any]:
        gains: dict[str, Any] = {
            loop: dict(zip(GAIN_NAMES, map(float, row), strict=True))
            for loop, row in zip(self.loops, self.gains, strict=True)
        }
        if self.config.actuator == "hydraulic":
            gains["force_loop_gain"] = self.force_loop_gain_dict()
        if self.output_filter is not None:
            gains["output_filter"] = self.output_filter
        return gains

    def _reset_rows(self, mask: NDArray[np.bool_], new_batch: bool) -> None:
        if new_batch:
            shape = (self._batch, len(self.loops))
            self._integral, self._previous, self._derivative, self._output = (
                np.zeros(shape) for _ in range(4)
            )
            self._fresh = np.ones(self._batch, dtype=bool)
        else:
            self._integral[mask] = 0.0
            self._derivative[mask] = 0.0
            self._output[mask] = 0.0
            self._fresh[mask] = True

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        error = -self.measured(obs)
        # Derivative of the error through a first-order low-pass (backward Euler).
        change = np.where(self._fresh[:, None], 0.0, error - self._previous)
        tau = self.derivative_filter
        self._derivative = (tau * self._derivative + change) / (tau + self.dt)
        self._previous = error
        self._fresh[:] = False
        kp, ki, kd = self.gains.T
        integral = self.leak * self._integral + error * self.dt
        force = kp * error + ki * integral + kd * self._derivative
        demand = force / self.force_max
        # Anti-windup: freeze the integral where the demand saturates in its direction.
        winding = (np.abs(demand) > 1.0) & (np.sign(demand) == np.sign(ki * error))
        self._integral = np.where(winding, self._integral, integral)
        self._output = self._keep * self._output + (1.0 - self._keep) * np.clip(demand, -1, 1)
        return self.command_for(self._output * self.force_max, obs, self.force_loop_gain)
