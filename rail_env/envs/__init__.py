"""Gymnasium envs: QuarterBogie-v0 (single) and its batched forms."""

from rail_env.envs.quarter_bogie import QuarterBogieEnv
from rail_env.envs.vector import QuarterBogieSB3VecEnv, QuarterBogieVectorEnv

__all__ = ["QuarterBogieEnv", "QuarterBogieSB3VecEnv", "QuarterBogieVectorEnv"]
