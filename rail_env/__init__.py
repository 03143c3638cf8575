"""rail_env: a quarter railway bogie as a reinforcement-learning testbed.

Parts, each usable on its own:

* :mod:`rail_env.params` – physical parameters (paper Table I) and suspension limits;
* :mod:`rail_env.model` – the 3-DOF model built from M, C, K (equations 1-3), its modes
  and its python-control state space;
* :mod:`rail_env.actuators` – ideal, first-order lag and electro-hydraulic actuators;
* :mod:`rail_env.system` – bogie plus actuators as one ODE;
* :mod:`rail_env.integrator` – fixed-step RK4, batched;
* :mod:`rail_env.tracks` – step, bump, random (FRA, German PSDs) and measured tracks;
* :mod:`rail_env.track_spectrum` – which of those PSDs a measured profile is nearest;
* :mod:`rail_env.comfort` – ISO 2631-1 / EN 12299 weighting, VDV, Sperling Wz;
* :mod:`rail_env.reward` – the env's cost terms; :mod:`rail_env.scenarios` – episode tracks;
* :mod:`rail_env.envs` – the Gymnasium env ``QuarterBogie-v0`` and its batched forms.

``import rail_env`` registers ``QuarterBogie-v0``.
"""

import gymnasium as gym

from rail_env.params import BogieParams, SuspensionLimits

ENV_ID = "QuarterBogie-v0"

if ENV_ID not in gym.registry:
    # No max_episode_steps: the env truncates itself at episode_seconds.
    gym.register(
        id=ENV_ID,
        entry_point="rail_env.envs.quarter_bogie:QuarterBogieEnv",
        vector_entry_point="rail_env.envs.vector:QuarterBogieVectorEnv",
    )

__all__ = ["ENV_ID", "BogieParams", "SuspensionLimits"]
__version__ = "0.1.0"
