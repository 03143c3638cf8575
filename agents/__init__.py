"""Controllers for QuarterBogie-v0 behind one SB3-style ``predict()`` interface.

* :class:`PassiveController` – zero command (the passive bogie);
* :class:`PIDController` – the paper's proposal: PID on measured accelerations;
* :class:`SkyhookController` – force against the absolute velocity of coach / frame;
* :class:`LQRController` – discrete LQR on the linear model, cost = the reward's quadratic part;
* :class:`LQGController` – LQR on the model joined with the track's spectrum, Kalman filter of
  the track: the optimum of the reward's quadratic part for the linear model;
* :class:`MPCController` – LQG's filter and cost with the force limit as a constraint;
* :class:`PreviewMPCController` – MPC whose prediction follows the env's preview of the
  track ahead (envs with ``preview_seconds`` > 0);
* :class:`PPOAgent` – a trained PPO run (``PPOAgent.load(run_dir)``), its normalisation
  and env included.

``make_controller(name, env)`` builds one by name with its tuned gains
(``agents/gains/*.json``, written by ``python -m agents.tune``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from agents.base import (
    CONTROLLERS,
    PREVIEW_CONTROLLERS,
    Controller,
    make_controller,
    observation_for,
)

if TYPE_CHECKING:
    from agents.lqg import LQGController
    from agents.lqr import LQRController
    from agents.mpc import MPCController, PreviewMPCController
    from agents.passive import PassiveController
    from agents.pid import PIDController
    from agents.ppo import PPOAgent
    from agents.skyhook import SkyhookController

# Each class is imported on first use: LQG and MPC bring python-control (with SciPy's
# signal module and matplotlib, 2.3 s), PPO runs torch, and a command line such as
# train.py needs only some of them.
_HOME = {
    "LQGController": "agents.lqg",
    "LQRController": "agents.lqr",
    "MPCController": "agents.mpc",
    "PreviewMPCController": "agents.mpc",
    "PassiveController": "agents.passive",
    "PIDController": "agents.pid",
    "PPOAgent": "agents.ppo",
    "SkyhookController": "agents.skyhook",
}

__all__ = [
    "CONTROLLERS",
    "PREVIEW_CONTROLLERS",
    "Controller",
    "LQGController",
    "LQRController",
    "MPCController",
    "PIDController",
    "PPOAgent",
    "PassiveController",
    "PreviewMPCController",
    "SkyhookController",
    "make_controller",
    "observation_for",
]


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
