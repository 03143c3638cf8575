"""The benchmark scripts still run against today's API (tiny sizes; no timing is judged)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import bench_env


@pytest.mark.parametrize("step_infos", [True, False])
def test_bench_env_measures_the_sb3_face(step_infos):
    assert bench_env.sb3_rate(4, 1, step_infos) > 0


def test_bench_env_measures_single_batched_and_naive():
    assert bench_env.single_env_rate("QuarterBogie-v0", 5, 1, track="random") > 0
    assert bench_env.batched_rate(4, 1, track="random", preview_seconds=0.1) > 0
    assert bench_env.naive_scipy_rate(2, 1) > 0


@pytest.mark.parametrize("name", ["bench_integrator", "comfort_floor", "ppo_vs_baselines"])
def test_the_other_benchmarks_import(name):
    module = __import__(name)
    assert callable(module.main)
