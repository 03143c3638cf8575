"""QuarterBogie-v0: active suspension of a quarter railway bogie."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from numpy.typing import NDArray

from rail_env.envs.core import OBS_BOUND, BogieBatch, EnvConfig, ObservationLayout
from rail_env.params import plain
from rail_env.system import SuspensionSystem


def check_action(action: Any, n: int) -> NDArray[np.float64]:
    """Validate one action: shape ``(n,)`` (a scalar is accepted for n = 1), all finite,
    numbers (not bools: a discrete agent's True ran as a full command)."""
    try:  # a ragged list fails in asarray, a string in astype
        given = np.asarray(action)
        a = given.astype(np.float64, copy=False)
    except (TypeError, ValueError):
        raise ValueError(f"action must be {n} number(s), got {action!r}") from None
    if given.dtype == np.bool_:
        raise ValueError(f"action must be {n} number(s) in [-1, 1], got booleans: {action!r}")
    if a.shape != (n,):
        if a.ndim == 0 and n == 1:
            a = a.reshape(1)
        else:
            raise ValueError(f"action must have shape ({n},), got shape {a.shape}: {action!r}")
    if not all(map(math.isfinite, a.tolist())):
        raise ValueError(f"action must be finite, got {action!r}")
    return a


class SpecTrackAsText:
    """``spec`` as gym.make and gym.make_vec set it, a track given as a Path kept as its
    str: ``spec.to_json()`` writes the kwargs as JSON, which has no Path."""

    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        track = value.kwargs.get("track") if value is not None else None
        if value is not None and isinstance(track, os.PathLike):
            value = dataclasses.replace(value, kwargs={**value.kwargs, "track": os.fspath(track)})
        self._spec = value


class QuarterBogieEnv(SpecTrackAsText, gym.Env):
    """Active suspension of a quarter railway bogie running over a track.

    ## Description

    The quarter ICF bogie of the paper *Analytical Modeling of Railway Suspension System
    using MATLAB Simulink*: coach (m1 = 8000 kg), bogie frame (m2 = 653.75 kg) and
    wheel-axle (m3 = 1500 kg), on the secondary suspension (k1, c1), the primary
    suspension (k2, c2) and the wheel-rail contact spring (k3), in vertical motion over
    a track. Actuators act across the secondary suspension, the primary suspension or
    both; the agent commands their force to make the ride smoother than the passive
    bogie. The equations of motion (paper, eqs. 1-3) are built from M, C, K and integrated
    with classical RK4 (sub-steps derived from the fastest mode, track evaluated at every
    stage). Bump stops are stiff springs beyond the stroke clearances.

    ## Action Space

    ``Box(-1, 1, (n,), float32)``, n = 1 for ``secondary`` or ``primary``, 2 for ``both``
    (secondary first). The command is a fraction of each actuator's force limit
    (``SuspensionLimits``, 12 kN by default): the force itself (``ideal``), the set-point
    of a first-order lag (``lag``, 1/60 s), or the servo-valve spool opening
    (``hydraulic``). Actions are clipped to [-1, 1]; a non-finite action, a boolean one
    or one of the wrong shape raises ``ValueError``. Zero action with the ideal actuator
    is the passive bogie.

    ## Observation Space

    ``Box(-1e4, 1e4, (d,), float32)`` (entries clipped there, far beyond any real
    input). With ``observation="sensors"`` (default), only what
    an active suspension measures, each divided by a typical magnitude:

    | index | observation | scale |
    |---|---|---|
    | 0 | secondary stroke u1 - u2 | 4 mm (clearance / 10) |
    | 1 | primary stroke u2 - u3 | 2.5 mm (clearance / 10) |
    | 2, 3 | secondary, primary stroke rates | 0.05 m/s |
    | 4, 5 | coach, frame absolute velocities (inertial sensors) | 0.05 m/s |
    | 6, 7 | coach, frame absolute accelerations | 0.5, 2 m/s² |
    | 8.. | actuator force(s) / force limit; spool position / travel (hydraulic) | |
    | last 8 (3 for Sperling) | states of the comfort weighting filter | RMS for 1 m/s² input |

    Absolute levels are never observed (no sensor on a vehicle reads one, and a measured
    line's level climbs metres over its grades). The filter
    states make the reward a function of the observation (Markov). With
    ``observation="full"`` the first 8 entries are replaced by the 6 of the privileged
    true state relative to the track: ``(u1 - t, u2 - t, u3 - t) / 5 mm`` and ``(u1',
    u2', u3') / 0.05 m/s``. ``env.unwrapped.observation_layout`` names every entry
    (``names``: ``secondary_stroke``, ..., ``coach_accel``, ``secondary_force``,
    ``comfort_filter_0``, ...; ``.index(name)`` finds one) and holds the scales each was
    divided by (``scales``, SI).

    With ``preview_seconds`` > 0 the observation ends with K (``preview_points``) more
    entries, ``track_ahead_1`` .. ``track_ahead_K``: the track level at ``t + k
    preview_seconds / K`` minus the level at ``t`` (the end of the step), over 5 mm. This
    is what a track-geometry map with the vehicle's position, or sensors on a leading
    axle (a wheelbase ahead: 2.5 m is 0.08 s at 30 m/s), would tell the controller. The
    classical controllers of ``agents`` ignore these entries. Near the episode's end
    the preview reads past the run: a random track goes on there as its periodic
    profile (the same random process); a measured profile holds its last level (a
    warning says so when the env reads a profile too short for it).

    The preview is exact unless measured (``preview_error``, ``preview_offset``): then
    each entry is ``m(x + d + e) - m(x + e)``, ``m`` the track level plus a level error
    fixed along the track (white, RMS ``preview_error``, on a 0.25 m grid, linear in
    between: a point reads the same at every look, so looking again does not average it
    out), ``e`` a position error drawn once an episode (RMS ``preview_offset``; in the
    reset info's ``scenario``).

    ## Rewards

    ``reward = -sum_k w_k * term_k`` per step, terms of :mod:`rail_env.reward`, each
    a squared ratio to a reference scale so the passive bogie on FRA class 4 at 30 m/s
    scores about 1 on it:

    * ``comfort``: (a_w / 0.3 m/s²)², a_w the ISO 2631-1 Wk (or EN 12299 Wb, or
      Sperling's B(f)) weighted coach acceleration, filtered at the integrator's
      sub-step rate;
    * ``secondary_stroke``, ``primary_stroke``: (stroke / (clearance / 50))²;
    * ``effort``: mean of (F / (F_max / 4))²;
    * ``wheel_load``: (k3 (t - u3) / (0.05 static wheel load))²;
    * ``bump_stop``: (depth beyond the clearance / 1 mm)², summed over both suspensions.

    Default weights: comfort 1, strokes 0.01 each, effort 0.02, wheel load 0.05, bump
    stop 10. ``info["reward_terms"]`` has every term every step.

    ## Starting State

    At rest in static equilibrium on the track at t = 0: the three displacements equal
    the track's level just before t = 0 (zero for the step, bump and random tracks,
    whose level starts at zero; a measured profile's level where the episode starts:
    its first sample, or ``profile_start`` past it), velocities, actuator and filter
    states zero. A step at t = 0 is therefore still a step.

    ## Episode End

    No termination: a bump-stop contact is a stiff spring and a penalty, never an early
    end (with a cost-only reward an early end would be a gift). Truncation at
    ``episode_seconds``; a step after it warns once (call ``reset()``). A non-finite
    state raises ``FloatingPointError``; ``step()`` or ``render()`` before the first
    ``reset()`` raises ``gymnasium.error.ResetNeeded``.

    ## Info

    Every step (and at reset): ``time`` (s), ``state`` (``[u1, u2, u3, u1', u2', u3']``,
    absolute, m and m/s), ``accel`` (``[u1'', u2'', u3'']``, m/s²), ``track`` (level at
    the end of the step, m), ``force`` (actuator forces, N), ``weighted_accel`` (the
    weighted coach acceleration behind the comfort term, m/s²), ``reward_terms``. At
    reset also ``params`` (the BogieParams used, as a dict) and ``scenario`` (the
    track). At the episode's last step also ``episode_weighted_rms_accel`` (a_w over
    the episode, m/s²) and ``episode_reward_terms`` (each term summed over it).
    ``accel`` is the acceleration at the control instants only: weighted afterwards, its
    record aliases what a force stepping every ``dt`` puts above ``1 / (2 dt)`` (for the
    tuned PID, a secondary a_w a fifth too high); ``weighted_accel`` is filtered at the
    RK4 sub-step rate.

    ## Arguments

    * ``placement``: ``"secondary"`` (default) | ``"primary"`` | ``"both"``.
    * ``actuator``: ``"ideal"`` (default) | ``"lag"`` | ``"hydraulic"``.
    * ``track``: ``"mixed"`` (default; per episode a step, bump or random track with
      randomised amplitude, spectrum and speed: the track options below then set only
      the tracks a reset asks for, and the first reset that draws warns of those
      given) | ``"step"`` | ``"bump"`` | ``"random"`` |
      the path (a str or ``Path``) of a profile CSV (columns ``distance,level`` in m),
      run from its first sample, or ``profile_start`` m past it (``"random"``: a start
      drawn per episode from ``self.np_random``, uniform over those whose episode and
      preview the section covers; the scenario info's ``start``); past its last sample
      the level holds (a UserWarning says so when the section from its start is shorter
      than an episode, when it is more than twice an episode and every episode starts
      at the same place, and when its level changes faster than 0.15 m per metre:
      levels in mm, say). ``profile_start`` with a step, bump or random track warns:
      it starts nothing there.
    * ``step_amplitude`` (0.01 m; 1.0 is the paper's unit step), ``step_time`` (0.5 s),
      ``bump_height`` (0.01 m), ``bump_length`` (2 m), ``spectrum`` (``"fra4"``; any of
      ``rail_env.tracks.SPECTRA``), ``speed`` (30 m/s, at most 160). The bump starts after 0.5 s; a
      step or bump asked for that the episode does not reach whole warns.
    * ``dt``: control period, 0.01 s (100 Hz: well above the coach bounce at 3 Hz);
      at most 0.1 s.
    * ``episode_seconds``: 10 s (several hundred metres of track), run as the nearest
      whole number of control steps (``round(episode_seconds / dt)``: 3333 steps, 9.999 s,
      at ``dt=0.003``).
    * ``observation``: ``"sensors"`` (default) | ``"full"``.
    * ``weighting``: ``"Wk"`` (default, ISO 2631-1) | ``"Wb"`` (EN 12299) |
      ``"Sperling"`` (the B(f) of Sperling's Wz, which is ``(100 a_B)^(2/6.67)`` of
      its weighted RMS a_B in m/s²: a reward on it follows Wz; 3 filter states, not 8).
    * ``reward_weights``: dict of some of the weights above.
    * ``params``: a ``BogieParams`` (paper Table I by default); ``limits``: a
      ``SuspensionLimits``. Either may be a dict of some of its fields (as a YAML
      ``--config`` gives it, or the reset info's ``"params"``), the rest at defaults.
    * ``randomize_params``: False; if True each episode draws the coach mass between
      0.85 (tare) and 1.15 (laden) times ``params``'s (6.8-9.2 t for the paper's 8 t)
      and +-10 % on every stiffness and damping, from ``self.np_random``; the values
      are in the reset info under ``"params"``. The RK4 sub-step stays the one derived
      for the nominal parameters.
    * ``bump_stops``: True (default) models the stops as stiff springs beyond the
      clearances; False gives the purely linear model of the paper (e.g. to reproduce
      its unit step, whose strokes exceed any real clearance).
    * ``preview_seconds``: 0 (default: no preview); how far ahead the observation sees
      the track, s, at most 10. ``preview_points``: how many evenly spaced levels it holds
      (default one per control step: 50 for 0.5 s at 10 ms; coarser points cost the
      preview MPC much of its gain on the primary placement), at most 1000; it needs
      ``preview_seconds`` > 0.
    * ``preview_error``, ``preview_offset``: 0 (default: an exact preview); the RMS, m,
      of the measured preview's level error fixed along the track and of its position
      error an episode (above). Drawn from a generator each episode spawns from
      ``self.np_random`` after the sensor noise's, so the tracks and the noise are those
      of the exact preview. They need ``preview_seconds`` > 0.
    * ``sensor_noise``: 0 (default: ideal sensors); the RMS of white noise added to each
      measured entry of the observation, in that entry's scale above: 0.02 is 0.01 m/s²
      on the coach accelerometer, 0.08 mm on the secondary stroke, 1 mm/s on a velocity
      and 240 N on a 12 kN actuator's force. A dict gives entries their own RMS by name
      (``{"coach_accel": 0.05, "secondary_stroke": 0.01}``; the others exact). Not added
      to the comfort filter's states (the reward's bookkeeping) or to the preview.
      Drawn from a generator each episode spawns from ``self.np_random``, so the tracks
      are those without noise; ``info`` keeps the true values.
    * ``substeps``: RK4 sub-steps per control period (default derived; too few is refused).
    * ``actuator_options``: the actuator's own settings, e.g. ``{"time_constant": 0.01}``
      for ``lag`` (s); :func:`rail_env.actuators.actuator_option_names` lists them.
    * ``render_mode``: None | ``"rgb_array"``.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env  # registers QuarterBogie-v0
    >>> env = gym.make("QuarterBogie-v0", placement="both", track="random")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space.shape
    ((18,), (2,))
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info["reward_terms"])[:2]
    ['bump_stop', 'comfort']
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 (as Env declares it)

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.sim = BogieBatch(self.config, 1)
        n = self.sim.n_commands
        self.action_space = spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)
        self.observation_space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.sim.observation_size,), np.float32
        )
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.config.dt)}
        self._truncated = self._warned_past_end = False

    @property
    def system(self) -> SuspensionSystem:
        """The SuspensionSystem of the current episode."""
        return self.sim.systems[0]

    @property
    def observation_layout(self) -> ObservationLayout:
        """Names and scales of the observation entries."""
        return self.sim.observation_layout

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode. ``options`` may pick the scenario: ``{"track": "step",
        "step_amplitude": 1.0, ...}`` (any track argument of the constructor)."""
        self.sim.episode_track(options)  # bad options: an error before the seed is taken
        seed = plain(seed)  # np.int64 as the batch takes it (Gymnasium: an error)
        if isinstance(seed, bool):  # Gymnasium would seed True as 1; the batch refuses it
            raise ValueError(f"seed must be an integer >= 0 (or None), got {seed!r}")
        super().reset(seed=seed)
        self.sim.reset_env(0, self.np_random, options)
        self._truncated = self._warned_past_end = False
        return self.sim.observe()[0], self.sim.reset_info(0)

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        command = check_action(action, self.sim.n_commands)
        if self._truncated and not self._warned_past_end:
            # As CartPole warns of a step after termination (once, until the next reset)
            gym.logger.warn(
                "step() called after the episode was truncated at "
                f"episode_seconds={self.config.episode_seconds} s; call reset(): the "
                "steps after it are not part of the episode, its track or its statistics"
            )
            self._warned_past_end = True
        obs, reward, truncated, info = self.sim.step_single(command)
        self._truncated = truncated
        if truncated:
            info.update(self.sim.episode_summary(0))
        return obs, reward, False, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        from rail_env.envs.render import draw_bogie, warn_without_render_mode

        if self.render_mode != "rgb_array":
            warn_without_render_mode('gym.make("QuarterBogie-v0", render_mode="rgb_array")')
            return None
        self.sim.require_reset("render()")
        return draw_bogie(self.sim, 0)
