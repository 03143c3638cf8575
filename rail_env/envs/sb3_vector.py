"""QuarterBogie-v0 as a Stable-Baselines3 ``VecEnv``: N bogies stepped by one NumPy call.

Finished envs reset in the same step, with ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]``, as SB3's algorithms expect. The same batch as
:class:`~rail_env.envs.vector.QuarterBogieVectorEnv` (Gymnasium's face); env ``i``
seeded with ``seed + i`` follows the same trajectory as a
:class:`~rail_env.envs.quarter_bogie.QuarterBogieEnv` reset with ``seed + i``.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from rail_env.envs.core import EnvConfig
from rail_env.envs.vector import VectorFace, check_actions, check_render_mode, valid_seed


class _EnvView:
    """What ``get_attr``/``set_attr``/``env_method`` see of env ``i`` of an SB3 batch."""

    def __init__(self, owner: QuarterBogieSB3VecEnv, i: int) -> None:
        self._owner, self._i = owner, i

    def __getattr__(self, name: str) -> Any:  # only for names neither set nor defined
        if name.startswith("_"):
            raise AttributeError(name)
        known = sorted(n for n in dir(type(self)) if not n.startswith("_"))
        arguments = EnvConfig.argument_names()
        if name in arguments:
            hint = f"; the env's arguments are in get_attr('config'): config.{name}"
        elif near := difflib.get_close_matches(name, known, n=1):
            hint = f"; did you mean {near[0]!r}?"
        elif near := difflib.get_close_matches(name, arguments, n=1):
            hint = f"; did you mean config.{near[0]} (get_attr('config'))?"
        else:
            hint = ""
        raise AttributeError(
            f"env {self._i} of the batch has no attribute {name!r}{hint} (it has "
            f"{', '.join(known)}, and what set_attr gave it)"
        )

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
        """Env ``i`` alone starts a new episode (``env_method("reset", indices=[i])``);
        its ``reset_infos`` entry is that episode's, as after the batch's reset."""
        if not valid_seed(seed):
            raise ValueError(f"seed must be an integer >= 0 (or None), got {seed!r}")
        self._owner._reset_env(self._i, seed, options)
        info = self._owner.sim.reset_info(self._i)
        self._owner.reset_infos[self._i] = info
        return self._owner.sim.observe()[self._i], info

    def render(self) -> NDArray[np.uint8] | None:
        return self._owner.get_images()[self._i]


class QuarterBogieSB3VecEnv(VectorFace, VecEnv):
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
    >>> from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv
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
        num_envs = self.sim.num_envs  # checked, a Python int
        self.step_infos = bool(step_infos)
        self._views = [_EnvView(self, i) for i in range(num_envs)]
        super().__init__(num_envs, self.single_observation_space, self.single_action_space)
        if seed is not None:
            self.seed(seed)
        self._actions: NDArray[np.float64] | None = None
        self.reset_infos: list[dict[str, Any]] = [{} for _ in range(num_envs)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds ``seed + i`` for the next reset (SB3's rule); refused at once if negative,
        not at that reset."""
        if not valid_seed(seed):
            raise ValueError(f"seed must be an integer >= 0 (or None), got {seed!r}")
        return super().seed(None if seed is None else int(seed))  # np.int64: Gymnasium's error

    def reset(self) -> NDArray[np.float32]:
        for i in range(self.num_envs):  # a bad dict for one env resets none
            self.sim.episode_track(self._options[i] or None)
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
    def _checked_indices(self, indices: VecEnvIndices) -> list[int]:
        chosen = list(self._get_indices(indices))
        wrong = [i for i in chosen if not -self.num_envs <= i < self.num_envs]
        if wrong:  # a list's bare "index out of range", else
            raise IndexError(
                f"env indices {wrong} are out of range: the batch has {self.num_envs} envs "
                f"(indices 0 to {self.num_envs - 1})"
            )
        return chosen

    def _views_at(self, indices: VecEnvIndices) -> list[_EnvView]:
        return [self._views[i] for i in self._checked_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(v, attr_name) for v in self._views_at(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if attr_name == "render_mode":
            self.render_mode = check_render_mode(value)
            return
        if attr_name in EnvConfig.argument_names():  # setting it would change nothing
            raise AttributeError(
                f"{attr_name!r} is an argument of QuarterBogie-v0, fixed when the envs are "
                f"made: make a new QuarterBogieSB3VecEnv({attr_name}=...) (reset options "
                "change an episode's track)"
            )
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
        return [False for _ in self._checked_indices(indices)]

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return self._render_frames()
