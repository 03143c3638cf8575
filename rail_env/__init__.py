"""rail_env: a quarter railway bogie as a reinforcement-learning testbed.

Parts, each usable on its own:

* :mod:`rail_env.params` – physical parameters (paper Table I) and suspension limits;
* :mod:`rail_env.model` – the 3-DOF model built from M, C, K (equations 1-3);
* :mod:`rail_env.actuators` – ideal, first-order lag and electro-hydraulic actuators;
* :mod:`rail_env.system` – bogie plus actuators as one ODE;
* :mod:`rail_env.integrator` – fixed-step RK4, batched;
* :mod:`rail_env.tracks` – step, bump, random (FRA, German PSDs) and measured tracks;
* :mod:`rail_env.comfort` – ISO 2631-1 / EN 12299 weighting, VDV, Sperling Wz.
"""

from rail_env.params import BogieParams, SuspensionLimits

__all__ = ["BogieParams", "SuspensionLimits"]
__version__ = "0.1.0"
