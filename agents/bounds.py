"""What no policy can beat: the comfort of a controller that knows the whole track ahead.

With an ideal or lag actuator and the bump stops untouched, the bogie is linear and
time-invariant, so an episode's weighted coach acceleration is the passive one plus a
lower-triangular Toeplitz map (the response to a unit command) of the commands. The
commands in ``[-1, 1]`` that minimise its RMS, knowing the track, are a bounded least
squares problem (SciPy's ``lsq_linear``). Its optimum bounds from below the a_w of every
policy on that track, causal or not, that stays off the bump stops (all the baselines
and PPO do on the evaluation tracks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import toeplitz
from scipy.optimize import lsq_linear

from rail_env.envs import QuarterBogieVectorEnv


@dataclass(frozen=True)
class PreviewBound:
    """Per episode: the least RMS weighted coach acceleration (m/s²) and its commands."""

    weighted_rms_accel: NDArray[np.float64]  # (episodes,)
    actions: NDArray[np.float64]  # (steps, episodes, n_commands), in [-1, 1]
    passive_weighted_rms_accel: NDArray[np.float64]  # (episodes,)


def _weighted_accel(
    env_kwargs: dict[str, Any], seeds: list[int], options: Any, actions: NDArray
) -> NDArray[np.float64]:
    envs = QuarterBogieVectorEnv(num_envs=len(seeds), **env_kwargs)
    envs.reset(seed=list(seeds), options=options)
    out = np.zeros(actions.shape[:2])
    for k in range(actions.shape[0]):
        *_, info = envs.step(actions[k])
        if np.any(info["reward_terms"]["bump_stop"] > 0):
            raise ValueError("a bump stop was hit: the bogie is not linear there")
        out[k] = info["weighted_accel"]
    return out


def preview_bound(
    env_kwargs: dict[str, Any], seeds: list[int], options: Any = None
) -> PreviewBound:
    """The least a_w of any policy on these tracks, knowing each track in advance.

    Parameters
    ----------
    env_kwargs
        QuarterBogie-v0 keyword arguments; the actuator ``ideal`` or ``lag``, parameters
        not randomised.
    seeds, options
        The episodes, as for :func:`agents.rollout.run_episodes`.

    Examples
    --------
    >>> from agents.bounds import preview_bound
    >>> kw = {"track": "random", "episode_seconds": 0.5}
    >>> bound = preview_bound(kw, [1, 2])
    >>> bool(all(bound.weighted_rms_accel < bound.passive_weighted_rms_accel))
    True
    """
    if env_kwargs.get("actuator", "ideal") not in ("ideal", "lag"):
        raise ValueError(
            f"preview_bound needs a linear actuator ('ideal' or 'lag'), got "
            f"{env_kwargs['actuator']!r}"
        )
    if env_kwargs.get("randomize_params"):
        raise ValueError("preview_bound needs one bogie for all episodes (randomize_params=False)")
    probe = QuarterBogieVectorEnv(num_envs=1, **env_kwargs)
    steps, m, n = probe.config.max_steps, probe.sim.n_commands, len(seeds)
    zero = np.zeros((steps, n, m))
    passive = _weighted_accel(env_kwargs, seeds, options, zero)
    columns = []
    for j in range(m):  # the response to a unit command at step 0, on each track
        pulse = zero.copy()
        pulse[0, :, j] = 1.0
        response = _weighted_accel(env_kwargs, seeds, options, pulse) - passive
        spread = np.abs(response - response[:, :1]).max()
        if spread > 1e-9 * max(np.abs(response).max(), 1e-300):
            raise ValueError(f"the response to a command differs between tracks ({spread:.3g})")
        columns.append(toeplitz(response[:, 0], np.zeros(steps)))
    design = np.hstack(columns)  # a_w = passive + design @ [u_1 (steps), ..., u_m (steps)]
    rms, actions = np.zeros(n), np.zeros((steps, n, m))
    for i in range(n):
        fit = lsq_linear(design, -passive[:, i], bounds=(-1.0, 1.0), method="trf", tol=1e-10)
        actions[:, i] = fit.x.reshape(m, steps).T
        rms[i] = np.sqrt(np.mean((passive[:, i] + design @ fit.x) ** 2))
    return PreviewBound(rms, actions, np.sqrt(np.mean(passive**2, axis=0)))
