"""Skyhook damping: a force against the absolute velocity of the sprung side."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import LoopController, gain_array, gain_number
from rail_env.envs.core import EnvConfig, ObservationLayout

# The velocity each actuator's skyhook damper acts against.
SKYHOOK_SIGNALS = {"secondary": "coach_velocity", "primary": "frame_velocity"}
FALLBACK = {"secondary": 30e3, "primary": 5e3}  # N s/m


class SkyhookController(LoopController):
    """``F = -c_sky v``: secondary against the coach's, primary against the frame's velocity.

    The ideal skyhook damper (Karnopp) connects the body to the inertial "sky"; an
    actuator across the suspension realises it with an inertial velocity sensor.

    Parameters
    ----------
    config, layout
        The env (use :meth:`from_env`).
    gains : dict or array_like, optional
        ``{"secondary": c_sky, "primary": c_sky}`` in N s/m, or one value per actuator.
        Default: the tuned values shipped for the placement and actuator.
    force_loop_gain : float or dict, optional
        Hydraulic actuator only: gain of the inner force loop, one for all loops or
        ``{loop: gain}``; default tuned, else 3.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import SkyhookController
    >>> sky = SkyhookController.from_env(gym.make("QuarterBogie-v0"), gains={"secondary": 4e4})
    >>> sky.gains.tolist()
    [40000.0]
    """

    name = "skyhook"
    loop_signals = SKYHOOK_SIGNALS
    fallback = FALLBACK

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        gains: dict[str, float] | ArrayLike | None = None,
        force_loop_gain: float | dict[str, float] | None = None,
    ) -> None:
        super().__init__(config, layout, gains, force_loop_gain)

    def _check_gains(self, gains: Any) -> NDArray[np.float64]:
        what, every = "must be a finite number >= 0 N s/m", "must be finite numbers >= 0 N s/m"
        if isinstance(gains, dict):
            missing = [loop for loop in self.loops if loop not in gains]
            if missing:
                raise ValueError(f"skyhook gains need {list(self.loops)}; missing {missing}")
            arr = np.array(
                [
                    gain_number(gains[loop], f"the skyhook gain of loop {loop!r} {what}")
                    for loop in self.loops
                ]
            )
        else:
            arr = np.atleast_1d(gain_array(gains, f"skyhook gains {every}"))
            if arr.shape != (len(self.loops),):
                raise ValueError(
                    f"skyhook needs {len(self.loops)} gain(s) for {list(self.loops)}, "
                    f"got shape {arr.shape}"
                )
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"skyhook gains {every}, got {arr.tolist()}")
        return arr

    def gains_dict(self) -> dict[str, float]:
        return {loop: float(c) for loop, c in zip(self.loops, self.gains, strict=True)}

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        velocity = self.measured(obs)
        force = np.clip(-self.gains * velocity, -self.force_max, self.force_max)
        return self.command_for(force, obs, self.force_loop_gain)
