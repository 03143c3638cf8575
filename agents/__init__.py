"""Controllers for QuarterBogie-v0 behind one SB3-style ``predict()`` interface.

* :class:`PassiveController` – zero command (the passive bogie);
* :class:`PIDController` – the paper's proposal: PID on measured accelerations;
* :class:`SkyhookController` – force against the absolute velocity of coach / frame;
* :class:`LQRController` – discrete LQR on the linear model, cost = the reward's quadratic part.

``make_controller(name, env)`` builds one by name with its tuned gains
(``agents/gains/*.json``, written by ``python -m agents.tune``).
"""

from agents.base import CONTROLLERS, Controller, make_controller
from agents.lqr import LQRController
from agents.passive import PassiveController
from agents.pid import PIDController
from agents.skyhook import SkyhookController

__all__ = [
    "CONTROLLERS",
    "Controller",
    "LQRController",
    "PIDController",
    "PassiveController",
    "SkyhookController",
    "make_controller",
]
