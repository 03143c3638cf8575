"""Batched QuarterBogie envs: N bogies stepped by one NumPy call.

Two faces of the same :class:`~rail_env.envs.core.BogieBatch`:

* :class:`QuarterBogieVectorEnv`, a :class:`gymnasium.vector.VectorEnv` (the pattern of
  Gymnasium's ``CartPoleVectorEnv``; ``gym.make_vec("QuarterBogie-v0", num_envs=N)``
  builds it). Finished envs reset on the *next* step (``AutoresetMode.NEXT_STEP``), infos
  are a dict of arrays.
* :class:`QuarterBogieSB3VecEnv`, a Stable-Baselines3 ``VecEnv``: finished envs reset in
  the same step, with ``infos[i]["terminal_observation"]`` and
  ``infos[i]["TimeLimit.truncated"]``, as SB3's algorithms expect.

Env ``i`` seeded with ``seed + i`` follows the same trajectory as a
:class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv` reset with ``seed + i``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from rail_env.envs.core import OBS_BOUND, BogieBatch, EnvConfig, params_dict
from rail_env.reward import TERMS


def check_actions(actions: Any, num_envs: int, n: int) -> NDArray[np.float64]:
    """Validate a batch of actions: shape ``(num_envs, n)``, all finite."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 1 and n == 1 and a.shape[0] == num_envs:
        a = a[:, None]
    if a.shape != (num_envs, n):
        raise ValueError(f"actions must have shape ({num_envs}, {n}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.nonzero(~np.all(np.isfinite(a), axis=1))[0].tolist()
        raise ValueError(f"actions must be finite; env(s) {bad} received {a[bad].tolist()}")
    return a


def _seeds(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"expected {num_envs} seeds, got {len(seeds)}")
    return seeds


class _Batched:
    """What both vector faces share: the batch, the per-env generators, the spaces."""

    def _setup(self, num_envs: int, render_mode: str | None, kwargs: dict[str, Any]) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: ['rgb_array']")
        self.render_mode = render_mode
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

        return [draw_bogie(self.sim, i) for i in range(self.sim.num_envs)]


class QuarterBogieVectorEnv(_Batched, VectorEnv):
    """``num_envs`` QuarterBogie-v0 envs in one batch (Gymnasium vector API).

    Takes the keyword arguments of :class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv`
    plus ``num_envs``. Infos are a dict of arrays (``time``, ``state``, ``accel``,
    ``track``, ``force``) plus ``reward_terms``, a dict of arrays. At the last step of
    an episode they also hold ``episode_weighted_rms_accel`` and
    ``episode_reward_terms``; at an episode's start (the reset, and the autoreset step)
    ``params`` (the bogie's parameters, a dict of arrays) and ``scenario`` (the track's
    description, a dict of arrays), as the single env's reset info. Each comes with
    Gymnasium's ``_``-prefixed mask of the envs it is for.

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

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs: Any) -> None:
        self._setup(num_envs, render_mode, kwargs)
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
        ``options`` (one dict for all, or one per env, e.g. a scenario per env)."""
        if isinstance(options, (list, tuple)):
            per_env = list(options)
        else:
            per_env = [options] * self.num_envs
        if len(per_env) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} option dicts, got {len(per_env)}")
        for i, s in enumerate(_seeds(seed, self.num_envs)):
            self._reset_env(i, s, per_env[i])
        self._prev_done[:] = False
        return self.sim.observe(), self._start_infos(self._infos(), range(self.num_envs))

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray, NDArray, dict[str, Any]]:
        a = check_actions(actions, self.num_envs, self.sim.n_commands)
        self.sim.step(a)
        rewards = self.sim.reward
        truncated = self.sim.truncated.copy()
        done = self._prev_done
        started = np.nonzero(done)[0]
        for i in started:
            self._reset_env(int(i), None, None)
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
        return (
            self.sim.observe(),
            rewards,
            np.zeros(self.num_envs, dtype=bool),
            truncated,
            infos,
        )

    def _start_infos(self, infos: dict[str, Any], rows: Any) -> dict[str, Any]:
        """``infos`` with the ``params`` and ``scenario`` of the envs in ``rows``, which
        have just started an episode (Gymnasium's layout: arrays and ``_`` masks)."""
        for i in rows:
            start = {
                "params": params_dict(self.sim.env_params[i]),
                "scenario": dict(self.sim.scenarios[i]),
            }
            infos = self._add_info(infos, start, int(i))
        return infos

    def _infos(self) -> dict[str, Any]:
        s = self.sim
        return {
            "time": s.time.copy(),
            "state": s.state[:, :6].copy(),
            "accel": s.accel.copy(),
            "track": s.level.copy(),
            "force": s.force.copy(),
            "weighted_accel": s.weighted_accel.copy(),
            "reward_terms": {t: s.terms[:, k].copy() for k, t in enumerate(TERMS)},
        }

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        return tuple(self._render_frames()) if self.render_mode == "rgb_array" else None


class _EnvView:
    """What ``get_attr``/``set_attr``/``env_method`` see of env ``i`` of an SB3 batch."""

    def __init__(self, owner: QuarterBogieSB3VecEnv, i: int) -> None:
        self._owner, self._i = owner, i

    @property
    def np_random(self) -> np.random.Generator | None:
        return self._owner.rngs[self._i]

    @property
    def render_mode(self) -> str | None:
        return self._owner.render_mode

    @property
    def config(self) -> EnvConfig:
        return self._owner.config

    @property
    def scenario(self) -> dict[str, object]:
        return self._owner.sim.scenarios[self._i]

    @property
    def params(self) -> Any:
        return self._owner.sim.env_params[self._i]

    @property
    def system(self) -> Any:
        return self._owner.sim.systems[self._i]

    @property
    def time(self) -> float:
        return float(self._owner.sim.time[self._i])

    @property
    def observation_layout(self) -> Any:
        return self._owner.observation_layout

    @property
    def spec(self) -> None:
        return None

    @property
    def observation_space(self) -> gym.Space:
        return self._owner.observation_space

    @property
    def action_space(self) -> gym.Space:
        return self._owner.action_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self._owner._reset_env(self._i, seed, options)
        return self._owner.sim.observe()[self._i], self._owner.sim.reset_info(self._i)

    def render(self) -> NDArray[np.uint8] | None:
        return self._owner.get_images()[self._i]


class QuarterBogieSB3VecEnv(_Batched, VecEnv):
    """``num_envs`` QuarterBogie-v0 envs in one batch (Stable-Baselines3 VecEnv API).

    Takes the keyword arguments of :class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv`
    plus ``num_envs`` and ``seed`` (env i gets ``seed + i`` at the first reset), and
    ``step_infos``: with ``False`` each step's info dicts are empty but for the keys of
    an episode's end (``terminal_observation``, ``TimeLimit.truncated``,
    ``episode_scenario``, ``episode_weighted_rms_accel``, ``episode_reward_terms``),
    which is all SB3's training reads. SB3's API wants a dict per env and step, and
    building the full ones costs more than the simulation from a few dozen envs on; the
    trajectories are the same either way.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.envs.vector import QuarterBogieSB3VecEnv
    >>> venv = QuarterBogieSB3VecEnv(num_envs=2, seed=0, episode_seconds=0.02)
    >>> obs = venv.reset()
    >>> for _ in range(2):
    ...     obs, rewards, dones, infos = venv.step(np.zeros((2, 1)))
    >>> dones.tolist(), infos[0]["TimeLimit.truncated"], infos[0]["terminal_observation"].shape
    ([True, True], True, (17,))
    """

    def __init__(
        self,
        num_envs: int = 1,
        seed: int | None = None,
        render_mode: str | None = None,
        step_infos: bool = True,
        **kwargs: Any,
    ) -> None:
        self._setup(num_envs, render_mode, kwargs)
        self.step_infos = bool(step_infos)
        self._views = [_EnvView(self, i) for i in range(num_envs)]
        super().__init__(num_envs, self.single_observation_space, self.single_action_space)
        if seed is not None:
            self.seed(seed)
        self._actions: NDArray[np.float64] | None = None
        self.reset_infos: list[dict[str, Any]] = [{} for _ in range(num_envs)]

    def reset(self) -> NDArray[np.float32]:
        for i in range(self.num_envs):
            self._reset_env(i, self._seeds[i], self._options[i] or None)
            self.reset_infos[i] = self.sim.reset_info(i)
        self._reset_seeds()
        self._reset_options()
        return self.sim.observe()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = check_actions(actions, self.num_envs, self.sim.n_commands)

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray, list[dict]]:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        self.sim.step(self._actions)
        self._actions = None
        rewards = self.sim.reward.astype(np.float32)
        dones = self.sim.truncated.copy()
        infos = self.sim.step_infos() if self.step_infos else [{} for _ in range(self.num_envs)]
        obs = self.sim.observe()
        for row in np.nonzero(dones)[0]:
            i = int(row)
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = True  # never terminated: always a time limit
            infos[i]["episode_scenario"] = dict(self.sim.scenarios[i])
            infos[i].update(self.sim.episode_summary(i))
            self._reset_env(i, None, None)
            self.reset_infos[i] = self.sim.reset_info(i)
        if np.any(dones):
            obs = self.sim.observe()
        return obs, rewards, dones, infos

    def close(self) -> None:
        pass

    # -- attribute access through per-env views ---------------------------------
    def _views_at(self, indices: VecEnvIndices) -> list[_EnvView]:
        return [self._views[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(v, attr_name) for v in self._views_at(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if attr_name == "render_mode":
            self.render_mode = value
            return
        for view in self._views_at(indices):
            setattr(view, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        return [
            getattr(v, method_name)(*method_args, **method_kwargs) for v in self._views_at(indices)
        ]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return self._render_frames()
