"""Gymnasium envs: QuarterBogie-v0 (single) and its batched forms."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rail_env.envs.quarter_bogie import QuarterBogieEnv
from rail_env.envs.vector import QuarterBogieVectorEnv

if TYPE_CHECKING:
    from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv

__all__ = ["QuarterBogieEnv", "QuarterBogieSB3VecEnv", "QuarterBogieVectorEnv"]


def __getattr__(name: str) -> Any:
    # The SB3 face is loaded on first use: Stable-Baselines3 brings torch (2 s), which
    # the Gymnasium envs do not need.
    if name == "QuarterBogieSB3VecEnv":
        from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv

        return QuarterBogieSB3VecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
