"""Batched QuarterBogie envs: N bogies stepped by one NumPy call.

Two faces of the same :class:`~rail_env.envs.core.BogieBatch`:

* :class:`QuarterBogieVectorEnv`, a :class:`gymnasium.vector.VectorEnv` (the pattern of
  Gymnasium's ``CartPoleVectorEnv``; ``gym.make_vec("QuarterBogie-v0", num_envs=N)``
  builds it). Finished envs reset on the *next* step (``AutoresetMode.NEXT_STEP``, the
  default), in the same step (``SAME_STEP``) or when the caller resets them
  (``DISABLED``), as Gymnasium's own vector envs do; infos are a dict of arrays.
* :class:`~rail_env.envs.sb3_vector.QuarterBogieSB3VecEnv`, a Stable-Baselines3
  ``VecEnv``: finished envs reset in the same step, with
  ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``, as SB3's
  algorithms expect. It has a module of its own so that the Gymnasium envs do not import
  Stable-Baselines3 (and torch, 2 s).

Env ``i`` seeded with ``seed + i`` follows the same trajectory as a
:class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv` reset with ``seed + i``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from rail_env.envs.core import OBS_BOUND, BogieBatch, EnvConfig, params_dict
from rail_env.envs.quarter_bogie import SpecTrackAsText
from rail_env.reward import TERMS


def check_actions(actions: Any, num_envs: int, n: int) -> NDArray[np.float64]:
    """Validate a batch of actions: shape ``(num_envs, n)``, all finite, numbers (not
    bools)."""
    try:  # a ragged list fails in asarray, a string in astype
        given = np.asarray(actions)
        a = given.astype(np.float64, copy=False)
    except (TypeError, ValueError):
        raise ValueError(f"actions must be numbers, got {actions!r}") from None
    if given.dtype == np.bool_:
        raise ValueError(f"actions must be numbers in [-1, 1], got booleans: {actions!r}")
    if a.ndim == 1 and n == 1 and a.shape[0] == num_envs:
        a = a[:, None]
    if a.shape != (num_envs, n):
        raise ValueError(f"actions must have shape ({num_envs}, {n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.nonzero(~np.all(np.isfinite(a), axis=1))[0].tolist()
        raise ValueError(f"actions must be finite; env(s) {bad} received {a[bad].tolist()}")
    return a


def valid_seed(seed: object) -> bool:
    """Whether ``seed`` is one env's seed: None or an integer >= 0 (not a bool)."""
    return seed is None or (
        isinstance(seed, int | np.integer) and not isinstance(seed, bool) and bool(seed >= 0)
    )


def _seeds(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """One seed per env: ``seed + i`` for an int, or the list's; ValueError otherwise."""
    what = f"an integer >= 0 (env i gets seed + i), a list of {num_envs} of them (or None), or None"
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int | np.integer) and valid_seed(seed):
        return [int(seed) + i for i in range(num_envs)]
    if isinstance(seed, str | bytes | int | np.integer | float) or not hasattr(seed, "__len__"):
        raise ValueError(f"seed must be {what}, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"expected {num_envs} seeds, got {len(seeds)}")
    if not all(valid_seed(s) for s in seeds):
        raise ValueError(f"seed must be {what}, got {seeds!r}")
    return [None if s is None else int(s) for s in seeds]


def merge_infos(
    infos: dict[str, Any], per_env: Sequence[Mapping[str, Any]], rows: Sequence[int], num_envs: int
) -> dict[str, Any]:
    """``infos`` with the info dicts ``per_env`` of envs ``rows`` added as Gymnasium's
    ``VectorEnv._add_info`` adds them one env at a time (arrays typed by the first
    value, ``_`` masks, nested dicts alike; tested equal), but a key at a time: a reset
    of thousands of envs spent 31 µs an env in ``_add_info``."""
    for key in dict.fromkeys(k for info in per_env for k in info):
        pairs = [(i, info[key]) for i, info in zip(rows, per_env, strict=True) if key in info]
        index = [i for i, _ in pairs]
        first = pairs[0][1]
        array: Any
        if isinstance(first, dict):
            array = merge_infos(infos.get(key, {}), [v for _, v in pairs], index, num_envs)
        else:
            if key in infos:
                array = infos[key]
            elif type(first) in (int, float, bool) or isinstance(first, np.number):
                array = np.zeros(num_envs, dtype=type(first))
            elif isinstance(first, np.ndarray):
                array = np.zeros((num_envs, *first.shape), dtype=first.dtype)
            else:
                array = np.full(num_envs, None, dtype=object)
            if array.dtype == object:  # element by element: a value may be a sequence
                for i, value in pairs:
                    array[i] = value
            else:
                array[index] = [value for _, value in pairs]
        mask = infos.get(f"_{key}", np.zeros(num_envs, dtype=np.bool_))
        mask[index] = True
        infos[key], infos[f"_{key}"] = array, mask
    return infos


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` if the vector envs can draw it, else ValueError."""
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"unknown render_mode {render_mode!r}; valid: [None, 'rgb_array']")
    return render_mode


class VectorFace:
    """What both vector faces (Gymnasium's and SB3's) share: the batch, the per-env
    generators, the spaces."""

    def _setup(self, num_envs: int, render_mode: str | None, kwargs: dict[str, Any]) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.sim = BogieBatch(self.config, num_envs)
        self.rngs: list[np.random.Generator | None] = [None] * num_envs
        self.single_action_space: gym.Space = spaces.Box(
            -1.0, 1.0, (self.sim.n_commands,), np.float32
        )
        self.single_observation_space: gym.Space = spaces.Box(
            -OBS_BOUND, OBS_BOUND, (self.sim.observation_size,), np.float32
        )
        self.observation_layout = self.sim.observation_layout

    def _reset_env(self, i: int, seed: int | None, options: dict[str, Any] | None) -> None:
        rng = self.rngs[i]
        if seed is not None or rng is None:
            rng, _ = seeding.np_random(seed)
            self.rngs[i] = rng
        self.sim.reset_env(i, rng, options)

    def _render_frames(self) -> list[NDArray[np.uint8]]:
        from rail_env.envs.render import draw_bogie

        self.sim.require_reset("render()")
        return [draw_bogie(self.sim, i) for i in range(self.sim.num_envs)]


class QuarterBogieVectorEnv(SpecTrackAsText, VectorFace, VectorEnv):
    """``num_envs`` QuarterBogie-v0 envs in one batch (Gymnasium vector API).

    Takes the keyword arguments of :class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv`
    plus ``num_envs``. Infos are a dict of arrays (``time``, ``state``, ``accel``,
    ``track``, ``force``) plus ``reward_terms``, a dict of arrays. At the last step of
    an episode they also hold ``episode_weighted_rms_accel`` and
    ``episode_reward_terms``; at an episode's start (the reset, and the autoreset step)
    ``params`` (the bogie's parameters, a dict of arrays) and ``scenario`` (the track's
    description, a dict of arrays), as the single env's reset info. Each comes with
    Gymnasium's ``_``-prefixed mask of the envs it is for.

    ``autoreset_mode`` is Gymnasium's (:class:`gymnasium.vector.AutoresetMode`):

    * ``NEXT_STEP`` (the default): the step after an episode's last one resets that env
      (its reward 0, its action ignored);
    * ``SAME_STEP``: the last step resets it at once and returns the new episode's first
      observation; the last one is in ``infos["final_obs"]`` and that step's info (with
      the episode's a_w and summed terms) in ``infos["final_info"]``, each with its
      ``_`` mask;
    * ``DISABLED``: no env resets by itself; ``reset(options={"reset_mask": mask})``
      starts the finished ones, and stepping one before raises ``ResetNeeded``.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> import rail_env
    >>> envs = gym.make_vec("QuarterBogie-v0", num_envs=4, track="random")
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape
    (4, 17)
    >>> obs, rewards, terminations, truncations, infos = envs.step(np.zeros((4, 1)))
    >>> rewards.shape, infos["state"].shape
    ((4,), (4, 6))
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (as VectorEnv declares it)
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            valid = [m.value for m in AutoresetMode]
            raise ValueError(
                f"unknown autoreset_mode {autoreset_mode!r}; valid: AutoresetMode members or "
                f"{valid}"
            ) from None
        self._setup(num_envs, render_mode, kwargs)
        num_envs = self.sim.num_envs  # checked, a Python int
        # the instance's own copy: the class's dict is shared by every instance
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.num_envs = num_envs
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._prev_done = np.zeros(num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | Sequence[dict[str, Any] | None] | None = None,
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every env: ``seed`` (int: env i gets seed + i; or one per env) and
        ``options`` (one dict for all, or one per env, e.g. a scenario per env).

        As in Gymnasium's own vector envs, ``options={"reset_mask": mask}`` (a boolean
        array, one per env) resets only the envs where ``mask`` is True, with the dict's
        other options; the others go on with their episodes, and the start infos are
        for the envs reset.
        """
        rows: Sequence[int] = range(self.num_envs)
        if isinstance(options, Mapping) and "reset_mask" in options:
            options = dict(options)  # the caller's dict stays as it was
            rows = [int(i) for i in np.nonzero(self._reset_mask(options.pop("reset_mask")))[0]]
        if isinstance(options, (list, tuple)):
            per_env = list(options)
        else:
            per_env = [options] * self.num_envs
        if len(per_env) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} option dicts, got {len(per_env)}")
        seeds = _seeds(seed, self.num_envs)
        for i in rows:  # a bad dict for one env resets none
            self.sim.episode_track(per_env[i])
        for i in rows:
            self._reset_env(i, seeds[i], per_env[i])
        self._prev_done[rows] = False
        return self.sim.observe(), self._start_infos(self._infos(), rows)

    def _reset_mask(self, mask: Any) -> NDArray[np.bool_]:
        if (
            not isinstance(mask, np.ndarray)
            or mask.dtype != np.bool_
            or mask.shape != (self.num_envs,)
            or not mask.any()
        ):
            raise ValueError(
                f"options['reset_mask'] must be a boolean NumPy array of shape "
                f"({self.num_envs},) with at least one True (the envs to reset), got {mask!r}"
            )
        return mask

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray, NDArray, dict[str, Any]]:
        a = check_actions(actions, self.num_envs, self.sim.n_commands)
        if self.autoreset_mode is AutoresetMode.DISABLED and self._prev_done.any():
            from gymnasium.error import ResetNeeded

            raise ResetNeeded(
                f"env(s) {np.nonzero(self._prev_done)[0].tolist()} ended their episode: with "
                "autoreset_mode DISABLED, reset them first (reset(options={'reset_mask': "
                "mask}))"
            )
        self.sim.step(a)
        rewards = self.sim.reward
        truncated = self.sim.truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=bool)
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            return self._same_step_reset(rewards.copy(), terminated, truncated)
        started: Sequence[int] = ()
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            done = self._prev_done
            started = [int(i) for i in np.nonzero(done)[0]]
            for i in started:
                self._reset_env(i, None, None)
            rewards[done] = 0.0
            truncated[done] = False
        self._prev_done = truncated.copy()
        infos = self._start_infos(self._infos(), started)
        if truncated.any():  # Gymnasium's convention: an array and its "_" mask
            rows = np.nonzero(truncated)[0]
            a_w, sums = np.zeros(self.num_envs), np.zeros((self.num_envs, len(TERMS)))
            a_w[rows] = self.sim.episode_weighted_rms_accel(rows)
            sums[rows] = self.sim.episode_terms[rows]
            infos["episode_weighted_rms_accel"] = a_w
            infos["_episode_weighted_rms_accel"] = truncated.copy()
            infos["episode_reward_terms"] = {t: sums[:, k] for k, t in enumerate(TERMS)}
            infos["_episode_reward_terms"] = truncated.copy()
        return self.sim.observe(), rewards, terminated, truncated, infos

    def _same_step_reset(
        self, rewards: NDArray[np.float64], terminated: NDArray, truncated: NDArray
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray, NDArray, dict[str, Any]]:
        """Gymnasium's SAME_STEP: the finished envs start anew within this step; their
        last observation and step info go into ``final_obs`` and ``final_info``."""
        rows = [int(i) for i in np.nonzero(truncated)[0]]
        last = self.sim.observe()
        finals = [{**self.sim.step_info(i), **self.sim.episode_summary(i)} for i in rows]
        for i in rows:
            self._reset_env(i, None, None)
        infos = self._start_infos(self._infos(), rows)  # the restarted envs at their start
        if rows:  # as Gymnasium's _add_info lays them out: final_obs an array of objects
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in rows:
                final_obs[i] = last[i]
            infos["final_obs"], infos["_final_obs"] = final_obs, truncated.copy()
            infos = merge_infos(infos, [{"final_info": f} for f in finals], rows, self.num_envs)
        return self.sim.observe(), rewards, terminated, truncated, infos

    def _start_infos(self, infos: dict[str, Any], rows: Any) -> dict[str, Any]:
        """``infos`` with the ``params`` and ``scenario`` of the envs in ``rows``, which
        have just started an episode (Gymnasium's layout: arrays and ``_`` masks)."""
        rows = [int(i) for i in rows]
        starts = [
            {"params": params_dict(self.sim.env_params[i]), "scenario": self.sim.scenarios[i]}
            for i in rows
        ]
        return merge_infos(infos, starts, rows, self.num_envs)

    def _infos(self) -> dict[str, Any]:
        """This step's infos: arrays of their own, which later steps leave as they are
        (``time`` and ``weighted_accel`` are computed anew, the terms copied at once). The
        (N, k) arrays are copied in Fortran order: NumPy copies k long columns faster than
        N short rows (at N = 4096, 11 against 29 µs for the accelerations)."""
        s = self.sim
        terms = s.terms.copy()
        return {
            "time": s.time,
            "state": s.state[:, :6].copy(order="F"),
            "accel": s.accel.copy(order="F"),
            "track": s.level.copy(),
            "force": s.force.copy(order="F"),
            "weighted_accel": s.weighted_accel,
            "reward_terms": {t: terms[:, k] for k, t in enumerate(TERMS)},
        }

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        if self.render_mode != "rgb_array":
            from rail_env.envs.render import warn_without_render_mode

            warn_without_render_mode(
                'gym.make_vec("QuarterBogie-v0", num_envs=N, render_mode="rgb_array")'
            )
            return None
        return tuple(self._render_frames())
