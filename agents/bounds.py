"""What no policy can beat: the comfort of a controller that knows the whole track ahead.

With an ideal or lag actuator and the bump stops untouched, the bogie is linear and
time-invariant, so an episode's weighted coach acceleration is the passive one plus a
lower-triangular Toeplitz map (the response to a unit command) of the commands. The
commands in ``[-1, 1]`` that minimise its RMS, knowing the track, solve a bounded least
squares problem. Its optimum bounds from below the a_w of every policy on that track,
causal or not, that stays off the bump stops (all the baselines and PPO do on the
evaluation tracks). The bound reported is certified by weak duality from the solver's
answer, so an unconverged solver can only make it lower, never wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import toeplitz

from agents.mpc import box_qp
from agents.rollout import ActionReplay, run_episodes
from rail_env.envs import QuarterBogieVectorEnv

ITERATIONS = 3000  # secondary, 16 tracks of 10 s: bound and reached agree to 4 digits


@dataclass(frozen=True)
class PreviewBound:
    """Per episode, m/s²: a certified lower bound on the RMS weighted coach acceleration,
    what the solver's commands ``actions`` reach (the bound's gap is the difference),
    and the passive bogie's."""

    weighted_rms_accel: NDArray[np.float64]  # (episodes,)
    achieved: NDArray[np.float64]  # (episodes,)
    actions: NDArray[np.float64]  # (steps, episodes, n_commands), in [-1, 1]
    passive_weighted_rms_accel: NDArray[np.float64]  # (episodes,)


def _weighted_accel(
    env_kwargs: dict[str, Any], seeds: list[int], options: Any, actions: NDArray
) -> NDArray[np.float64]:
    episodes = run_episodes(ActionReplay(actions), env_kwargs, seeds, options, dense=False)
    if episodes.bump_stop_steps().any():
        raise ValueError("a bump stop was hit: the bogie is not linear there")
    return episodes.weighted_accel


def preview_bound(
    env_kwargs: dict[str, Any],
    seeds: list[int],
    options: Any = None,
    iterations: int = ITERATIONS,
) -> PreviewBound:
    """The least a_w of any policy on these tracks, knowing each track in advance.

    Parameters
    ----------
    env_kwargs
        QuarterBogie-v0 keyword arguments; the actuator ``ideal`` or ``lag``, parameters
        not randomised.
    seeds, options
        The episodes, as for :func:`agents.rollout.run_episodes`.
    iterations : int
        Of the bounded least-squares solver (:func:`agents.mpc.box_qp`). The bound is
        certified by weak duality whatever it reaches; more iterations tighten it.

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
    # min |passive + design u|² over |u| <= 1, every episode at once (one Hessian)
    u = box_qp(design.T @ design, passive.T @ design, np.zeros((n, m * steps)), iterations)
    residual = passive.T + u @ design.T  # (episodes, steps): the a_w these commands give
    # Weak duality: for any y, |h + G u|² >= 2 (y'h - |G'y|_1) - |y|² over the box; the
    # best multiple of the residual as y certifies a bound whatever the solver reached.
    slope = np.sum(residual * passive.T, axis=1) - np.abs(residual @ design).sum(axis=1)
    certified = np.maximum(slope, 0.0) ** 2 / np.maximum(np.sum(residual**2, axis=1), 1e-300)
    return PreviewBound(
        weighted_rms_accel=np.sqrt(certified / steps),
        achieved=np.sqrt(np.mean(residual**2, axis=1)),
        actions=u.reshape(n, m, steps).transpose(2, 0, 1),
        passive_weighted_rms_accel=np.sqrt(np.mean(passive**2, axis=0)),
    )
