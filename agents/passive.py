"""The passive bogie: zero command."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agents.base import Controller


class PassiveController(Controller):
    """Always commands zero force (with the ideal actuator: exactly the passive bogie).

    Examples
    --------
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> import rail_env
    >>> from agents import PassiveController
    >>> env = gym.make("QuarterBogie-v0", placement="both")
    >>> PassiveController.from_env(env).predict(np.zeros((3, 18)))[0].shape
    (3, 2)
    """

    name = "passive"

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.zeros((obs.shape[0], self.n_actions))
