import json
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import (
    C1,
    C2,
    K1,
    K2,
    K3,
    M1,
    M2,
    M3,
    assert_within,
    bogie_rates,
    exact_step_response,
    open_loop_ride,
    reference_matrices,
    solved_ride,
)
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

import rail_env
from rail_env.comfort import WEIGHTINGS, WeightingFilter
from rail_env.params import BogieParams
from rail_env.reward import TERMS
from rail_env.tracks import ProfileTrack
from rail_env.user_warnings import RailEnvWarning

try:  # the SB3 face needs torch: on a Python without it (README) the rest still runs
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
except ImportError:
    sb3_check_env = None
needs_sb3 = pytest.mark.skipif(sb3_check_env is None, reason="stable-baselines3 not installed")


def check_envs(env: gym.Env) -> None:
    """Gymnasium's env checker, then SB3's (stricter) where SB3 is installed."""
    gym_check_env(env.unwrapped)
    if sb3_check_env is not None:
        sb3_check_env(env.unwrapped, warn=True)


def make(**kwargs):
    return gym.make("QuarterBogie-v0", **kwargs)


def test_time_aware_observation_with_the_episode_s_steps():
    """README: wrappers reading max_episode_steps work once gym.make is given it."""
    from gymnasium.wrappers import TimeAwareObservation

    env = TimeAwareObservation(make(episode_seconds=0.3, max_episode_steps=30))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs[-1] == 0.0
    for k in range(1, 31):
        obs, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert obs[-1] == k and not terminated and truncated == (k == 30)


def test_registration():
    assert rail_env.ENV_ID in gym.registry
    env = gym.make("rail_env:QuarterBogie-v0")
    assert env.unwrapped.config.placement == "secondary"


def test_the_spec_makes_the_env_again_through_json():
    """Gymnasium's EnvSpec.to_json / from_json: the kwargs as JSON, a bogie's dataclass
    and a track given as a Path too (kept as its str; to_json raised TypeError on it)."""
    section = Path(__file__).parent.parent / "examples" / "fra4_synthetic_section.csv"
    env = gym.make("QuarterBogie-v0", track=section, params=BogieParams(coach_mass=9000.0))
    again = gym.make(gym.envs.registration.EnvSpec.from_json(env.spec.to_json()))
    assert again.unwrapped.config == env.unwrapped.config
    assert again.unwrapped.config.track == str(section)
    vector = gym.make_vec("QuarterBogie-v0", num_envs=2, track=section)
    assert json.loads(vector.spec.to_json())["kwargs"]["track"] == str(section)


@pytest.mark.parametrize("observation", ["sensors", "full"])
@pytest.mark.parametrize("actuator", ["ideal", "lag", "hydraulic"])
@pytest.mark.parametrize("placement", ["secondary", "primary", "both"])
def test_checkers_pass_without_warnings(placement, actuator, observation):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(placement=placement, actuator=actuator, observation=observation)
        check_envs(env)
    n = 2 if placement == "both" else 1
    assert env.action_space == gym.spaces.Box(-1, 1, (n,), np.float32)
    assert env.observation_space.dtype == np.float32


@pytest.mark.parametrize("weighting", WEIGHTINGS)
@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_checkers_pass_for_every_weighting(actuator, weighting):
    """The observation ends with the weighting filter's states, however many it has."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(placement="both", actuator=actuator, weighting=weighting)
        check_envs(env)
    names = env.unwrapped.observation_layout.names
    fs = 1.0 / env.unwrapped.sim.integrator.h
    n = WeightingFilter(weighting, fs).n_states
    assert [k for k in names if k.startswith("comfort_filter")] == [
        f"comfort_filter_{i}" for i in range(n)
    ]
    assert names[-n:] == tuple(f"comfort_filter_{i}" for i in range(n))


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_checkers_pass_with_sensor_noise(actuator):
    """Gymnasium's checker resets twice with one seed and compares: the noise repeats."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(actuator=actuator, sensor_noise=0.02, preview_seconds=0.05)
        check_envs(env)


def run_step(amplitude, step_time, bump_stops, seconds=3.0, **kwargs):
    env = make(
        track="step",
        step_amplitude=amplitude,
        step_time=step_time,
        episode_seconds=seconds,
        bump_stops=bump_stops,
        **kwargs,
    )
    env.reset(seed=0)
    times, states = [], []
    truncated = False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.zeros(1))
        assert not terminated
        times.append(info["time"])
        states.append(info["state"])
    return np.array(times), np.array(states)


def test_passive_unit_step_matches_matrix_exponential():
    # The paper's unit step (strokes far beyond any clearance: the linear model).
    t, x = run_step(1.0, 0.0, bump_stops=False)
    assert t[-1] == pytest.approx(3.0)
    assert np.max(np.abs(x[:, :3] - exact_step_response(t)[:, :3])) <= 1e-5


def test_params_and_limits_as_mappings_as_a_yaml_config_gives_them():
    """A laden coach given as {"coach_mass": 12000} moves as equations (1)-(3) say a
    bogie with m1 = 12 000 kg does; the other fields stay Table I's. Unknown names are
    listed."""
    t, x = run_step(1.0, 0.0, bump_stops=False, seconds=1.0, params={"coach_mass": 12000.0})
    assert np.max(np.abs(x[:, :3] - exact_step_response(t, m1=12000.0)[:, :3])) <= 1e-5
    assert np.max(np.abs(x[:, 0] - exact_step_response(t)[:, 0])) > 0.05  # not the nominal
    env = make(limits={"secondary_force_max": 20e3}, actuator="ideal")
    env.reset(seed=0)
    assert env.step(np.ones(1))[4]["force"][0] == pytest.approx(20e3)
    with pytest.raises(ValueError, match=r"unknown BogieParams field\(s\) \['coach_mas'\]"):
        make(params={"coach_mas": 1.0})
    with pytest.raises(ValueError, match="coach_mass must be > 0"):
        make(params={"coach_mass": -1.0})
    with pytest.raises(TypeError, match="a mapping of its fields, got int"):
        make(params=3)


TABLE_I = {
    "coach_mass": M1, "frame_mass": M2, "wheelset_mass": M3,
    "secondary_stiffness": K1, "secondary_damping": C1,
    "primary_stiffness": K2, "primary_damping": C2, "contact_stiffness": K3,
}  # fmt: skip


@pytest.mark.parametrize("field", list(TABLE_I))
def test_every_bogie_parameter_reaches_the_equations(field):
    """Each of Table I's eight values changed by half (``params={field: ...}``): the
    env's passive step response is the exact one (matrix exponential) of M u'' + C u' +
    K u = [0, 0, k3 t] built here from the changed values (measured within 4.5e-6 of
    each state's range, the stiffer contact the farthest), and differs from Table I's."""
    p = {**TABLE_I, field: 1.5 * TABLE_I[field]}
    m = np.diag([p["coach_mass"], p["frame_mass"], p["wheelset_mass"]])
    k1, c1 = p["secondary_stiffness"], p["secondary_damping"]
    k2, c2, k3 = p["primary_stiffness"], p["primary_damping"], p["contact_stiffness"]
    k = np.array([[k1, -k1, 0], [-k1, k1 + k2, -k2], [0, -k2, k2 + k3]])
    c = np.array([[c1, -c1, 0], [-c1, c1 + c2, -c2], [0, -c2, c2]])
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    b = np.r_[0, 0, 0, np.linalg.solve(m, [0, 0, k3])]
    t, x = run_step(1.0, 0.0, bump_stops=False, seconds=1.0, params={field: p[field]})
    exact = np.array([np.linalg.solve(a, (expm(a * ti) - np.eye(6)) @ b) for ti in t])
    err = np.abs(x - exact).max(axis=0) / np.ptp(exact, axis=0)
    assert np.all(err <= 1e-5), err  # of each state's range, after a 1 m step
    assert np.max(np.abs(x - exact_step_response(t))) > 1e-2  # not Table I's bogie


@pytest.mark.parametrize("step_time", [0.0, 0.01234])
def test_small_step_with_bump_stops_is_still_linear(step_time):
    amplitude = 0.01  # strokes stay within the clearances
    t, x = run_step(amplitude, step_time, bump_stops=True, seconds=1.5)
    exact = exact_step_response(t, amplitude, delay=step_time)
    assert np.max(np.abs(x[:, :3] - exact[:, :3])) <= 1e-5 * amplitude


def closed_valve_step_response(times, amplitude, delay, actuator):
    """Exact response of the secondary hydraulic bogie with its valve closed (spool at
    rest: no orifice flow, so linear) to a track step: the cylinder is a leaky oil
    spring, P_L' = -beta P_L - alpha A (u1' - u2'), pushing coach and frame apart with
    A P_L (REFERENCE §4, Lin & Kanellakopoulos). Matrix exponential of the 7-state model."""
    a6, b6 = reference_matrices()
    a = np.zeros((7, 7))
    a[:6, :6] = a6
    area = actuator.area
    a[3, 6], a[4, 6] = area / M1, -area / M2
    a[6, 3], a[6, 4] = -actuator.alpha * area, actuator.alpha * area
    a[6, 6] = -actuator.leakage_beta
    b = np.r_[b6, 0.0]
    out = np.zeros((len(times), 7))
    for i, t in enumerate(times):
        if t > delay:
            out[i] = amplitude * np.linalg.solve(a, (expm(a * (t - delay)) - np.eye(7)) @ b)
    return out


def test_closed_valve_hydraulic_step_inside_a_control_step_matches_the_exact_solution():
    """A track step inside a control step and a sub-step (split there), through the
    hydraulic servo with the valve closed: the single env and a batch of 3 (the batch's
    vector-lane kernel) against the matrix exponential of the locked-cylinder model.
    0.5 mm keeps the load pressure below the supply pressure (its clip)."""
    amplitude, step_time, seconds = 5e-4, 0.01234, 1.0
    kw = {"actuator": "hydraulic", "track": "step", "step_amplitude": amplitude}
    kw |= {"step_time": step_time, "episode_seconds": seconds, "bump_stops": False}
    t, x = run_step(amplitude, step_time, False, seconds, actuator="hydraulic")
    actuator = make(**kw).unwrapped.system.actuators[0]
    exact = closed_valve_step_response(t, amplitude, step_time, actuator)
    assert np.abs(exact[:, 6]).max() < 0.8 * actuator.supply_pressure  # no clip
    assert np.max(np.abs(x[:, :3] - exact[:, :3])) <= 1e-5 * amplitude
    envs = rail_env.envs.QuarterBogieVectorEnv(num_envs=3, **kw)
    envs.reset(seed=0)
    batch = np.array([envs.step(np.zeros((3, 1)))[4]["state"] for _ in t])
    assert np.max(np.abs(batch[:, :, :3] - exact[:, None, :3])) <= 1e-5 * amplitude


def rollout(env, seed, steps, actions=None, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [obs]
    tracks = []
    for k in range(steps):
        a = np.zeros(env.action_space.shape) if actions is None else actions[k]
        obs, _, _, _, info = env.step(a)
        out.append(obs)
        tracks.append(info["track"])
    return np.array(out), np.array(tracks)


def test_same_seed_same_trajectory_different_seed_different_track():
    env = make(track="random")
    actions = np.random.default_rng(0).uniform(-1, 1, (100, 1))
    a1, t1 = rollout(env, 3, 100, actions)
    a2, t2 = rollout(make(track="random"), 3, 100, actions)
    _, t3 = rollout(env, 4, 100, actions)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(t1, t2)
    assert not np.allclose(t1, t3)


def test_mixed_draws_every_kind():
    env = make()
    kinds = {env.reset(seed=s)[1]["scenario"]["kind"] for s in range(30)}
    assert kinds == {"step", "bump", "random"}


def test_mixed_draws_what_docs_environment_md_says():
    """3000 resets of the default env against the table of docs/environment.md: step 20 %,
    bump 20 %, random 60 % (each within 4 binomial standard deviations), and every
    drawn quantity spanning its range, both signs, every spectrum."""
    env = make()
    env.reset(seed=0)
    drawn = [env.reset()[1]["scenario"] for _ in range(3000)]
    by_kind = {k: [d for d in drawn if d["kind"] == k] for k in ("step", "bump", "random")}
    for kind, chance in (("step", 0.2), ("bump", 0.2), ("random", 0.6)):
        sd = np.sqrt(chance * (1 - chance) / len(drawn))
        assert len(by_kind[kind]) / len(drawn) == pytest.approx(chance, abs=4 * sd), kind

    def spans(values, low, high):
        values = np.asarray(values)
        margin = 0.03 * (high - low)  # a few hundred uniform draws come this near the ends
        return low <= values.min() < low + margin and high - margin < values.max() <= high

    steps, bumps = by_kind["step"], by_kind["bump"]
    assert spans([abs(d["amplitude"]) for d in steps], 0.002, 0.015)
    track_seconds = 10.0 + 0.01  # the episode's and one control step more
    assert spans([d["step_time"] for d in steps], 0.05 * track_seconds, 0.4 * track_seconds)
    assert spans([abs(d["height"]) for d in bumps], 0.005, 0.02)
    assert spans([d["length"] for d in bumps], 1.0, 10.0)
    for group in (bumps, by_kind["random"]):
        assert spans([d["speed"] for d in group], 15.0, 45.0)
    for group, key in ((steps, "amplitude"), (bumps, "height")):
        assert min(d[key] for d in group) < 0 < max(d[key] for d in group)  # up and down
    spectra = {"fra3", "fra4", "fra5", "fra6", "german-low", "german-high"}
    assert {d["spectrum"] for d in by_kind["random"]} == spectra


def test_reset_options_pick_the_scenario():
    env = make()
    _, info = env.reset(seed=0, options={"track": "step", "step_amplitude": 0.005})
    assert info["scenario"] == {"kind": "step", "amplitude": 0.005, "step_time": 0.5}
    _, info = env.reset(options={"track": "random", "spectrum": "german-high", "speed": 20.0})
    assert info["scenario"] == {"kind": "random", "spectrum": "german-high", "speed": 20.0}
    with pytest.raises(
        ValueError,
        match=r"reset option\(s\) \['stepamp'\] \('stepamp': did you mean 'step_amplitude'\?\); "
        r"valid options: \['track', 'st",
    ):
        env.reset(options={"stepamp": 1.0})


def test_profile_track_from_csv(tmp_path):
    path = tmp_path / "joint.csv"
    x = np.arange(0, 400.0, 0.5)
    path.write_text("distance,level\n" + "\n".join(f"{a},{0.003 * np.sin(a / 7)}" for a in x))
    env = make(track=str(path), speed=20.0)
    _, info = env.reset(seed=0)
    assert info["scenario"]["kind"] == "profile"
    for _ in range(10):
        _, _, _, _, info = env.step(np.zeros(1))
    assert info["track"] == pytest.approx(0.003 * np.sin(20.0 * 0.1 / 7), rel=1e-3)
    # the path as a Path, as a user holds it (an AttributeError, before)
    as_path = make(track=path, speed=20.0)
    assert as_path.unwrapped.config.track == str(path)
    _, start = as_path.reset(seed=0)
    assert start["scenario"]["kind"] == "profile" and start["scenario"]["path"] == str(path)
    for _ in range(10):
        _, _, _, _, by_path = as_path.step(np.zeros(1))
    assert by_path["track"] == info["track"]


@pytest.mark.parametrize(
    "kw",
    [{}, {"observation": "full", "placement": "both", "actuator": "lag"}],
    ids=["sensors", "full"],
)
def test_the_observation_layout_names_each_entry(kw):
    """Entry ``name`` times its scale is that quantity of the step's info: the docstring's
    table and the layout agree with the state, track, accelerations and forces."""
    env = make(track="random", **kw)
    env.reset(seed=4)
    for _ in range(30):
        obs, _, _, _, info = env.step(env.action_space.sample())
    u, v = info["state"][:3], info["state"][3:]
    physical = {
        "secondary_stroke": u[0] - u[1],
        "primary_stroke": u[1] - u[2],
        "secondary_stroke_rate": v[0] - v[1],
        "primary_stroke_rate": v[1] - v[2],
        "coach_accel": info["accel"][0],
        "frame_accel": info["accel"][1],
        "secondary_force": info["force"][0],
        "primary_force": info["force"][-1],
        **{f"{m}_velocity": v[j] for j, m in enumerate(("coach", "frame", "wheel"))},
        **{
            f"{m}_relative_displacement": u[j] - info["track"]
            for j, m in enumerate(("coach", "frame", "wheel"))
        },
    }
    layout = env.unwrapped.observation_layout
    assert len(layout.names) == obs.size == layout.scales.size
    checked = [name for name in layout.names if not name.startswith("comfort_filter_")]
    assert len(checked) >= 7
    in_si = layout.physical(obs)
    for name in checked:
        assert in_si[layout.index(name)] == pytest.approx(physical[name], rel=1e-5, abs=1e-9)
    # the scales of the class docstring's table, typed in: SI over the entry
    documented = {
        "secondary_stroke": 0.004,
        "primary_stroke": 0.0025,
        **dict.fromkeys(("secondary_stroke_rate", "primary_stroke_rate"), 0.05),
        **{f"{m}_velocity": 0.05 for m in ("coach", "frame", "wheel")},
        "coach_accel": 0.5,
        "frame_accel": 2.0,
        **dict.fromkeys(("secondary_force", "primary_force"), 12e3),
        **{f"{m}_relative_displacement": 0.005 for m in ("coach", "frame", "wheel")},
    }
    for name in checked:
        entry = obs[layout.index(name)]
        assert entry * documented[name] == pytest.approx(physical[name], rel=1e-5, abs=1e-9)


def test_episodes_start_along_a_profile(tmp_path):
    """profile_start="random": each episode starts at a start drawn from the env's seed,
    and its track is the file's level there (np.interp of the file's own columns),
    in the single env and in the batch; a fixed start is that start. (1e-14 m: the
    rounding of a chainage of 8 km.)"""
    path = tmp_path / "line.csv"
    x = 8000.0 + np.arange(0, 1500.0, 0.25)  # 1.5 km: 50 s at 30 m/s
    z = 0.003 * np.sin(x / 7) + 0.001 * np.cos(x / 1.3)
    np.savetxt(path, np.c_[x, z], delimiter=",", header="distance,level", comments="")
    seconds, preview = 2.0, 0.3
    kw = dict(track=str(path), speed=30.0, episode_seconds=seconds, profile_start="random")
    env = make(**kw, preview_seconds=preview)
    starts = []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        starts.append(info["scenario"]["start"])
        at_rest = np.interp(x[0] + starts[-1], x, z)  # on the level where it starts
        np.testing.assert_allclose(info["state"], [at_rest] * 3 + [0] * 3, rtol=0, atol=1e-14)
        levels = [env.step(np.zeros(1))[4]["track"] for _ in range(20)]
        chainage = x[0] + starts[-1] + 30.0 * 0.01 * np.arange(1, 21)
        np.testing.assert_allclose(levels, np.interp(chainage, x, z), rtol=0, atol=1e-14)
    assert len(set(starts)) == 6
    many = [env.reset(seed=seed)[1]["scenario"]["start"] for seed in range(200)]
    last = x[-1] - x[0] - (seconds + 0.01 + preview) * 30.0  # the episode and its preview
    assert 0 <= min(many) < 0.05 * last and 0.95 * last < max(many) <= last
    assert make(**kw, preview_seconds=preview).reset(seed=3)[1]["scenario"]["start"] == starts[3]
    # the batch: env i seeded seed + i starts where the single env seeded so does
    envs = gym.make_vec("QuarterBogie-v0", num_envs=3, **kw)
    _, infos = envs.reset(seed=10)
    single = [make(**kw).reset(seed=10 + i)[1]["scenario"]["start"] for i in range(3)]
    assert infos["scenario"]["start"].tolist() == single
    step = envs.step(np.zeros((3, 1), np.float32))[4]
    chainage = x[0] + np.array(single) + 30.0 * 0.01
    np.testing.assert_allclose(step["track"], np.interp(chainage, x, z), rtol=0, atol=1e-14)
    # a fixed start, and per episode as a reset option
    fixed = make(track=str(path), speed=30.0, profile_start=250.0)
    assert fixed.reset(seed=0)[1]["scenario"]["start"] == 250.0
    assert fixed.step(np.zeros(1))[4]["track"] == pytest.approx(np.interp(x[0] + 250.3, x, z))
    _, info = fixed.reset(seed=0, options={"profile_start": 0.0})
    assert info["scenario"]["start"] == 0.0
    assert make(track=str(path), speed=30.0).reset(seed=0)[1]["scenario"]["start"] == 0.0
    # every episode on the same 300 m of a 1.5-km section: said once, at make
    with pytest.warns(UserWarning, match=r"1500 m long, and every episode runs the same 300 m"):
        make(track=str(path), speed=30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(**kw)  # random starts
        make(track=str(path), speed=30.0, profile_start=1000.0)  # 500 m on: under 2 episodes
    with pytest.warns(UserWarning, match=r"from profile_start=1300 m covers 6.66 s at 30 m/s"):
        make(track=str(path), speed=30.0, profile_start=1300.0)  # 200 m left
    with pytest.raises(ValueError, match=r"start must be in \[0, 1499.75\] m"):
        make(track=str(path), speed=30.0, profile_start=1600.0)
    with pytest.raises(ValueError, match=r"profile_start must be a distance >= 0 m .* 'random'"):
        make(track=str(path), profile_start="middle")
    # a spreadsheet's upper-case extension is a profile all the same (its start was ignored)
    upper = path.rename(path.with_name("LINE.CSV"))
    assert make(track=str(upper), speed=30.0, profile_start=250.0).reset(seed=0)[1]["scenario"] == {
        "kind": "profile",
        "path": str(upper),
        "speed": 30.0,
        "start": 250.0,
    }


def test_a_profile_shorter_than_the_episode_is_flagged_once(tmp_path):
    path = tmp_path / "short.csv"
    x = np.arange(0, 100.5, 0.5)  # 100 m: 5 s at 20 m/s, half the default 10-s episode
    path.write_text("distance,level\n" + "\n".join(f"{a},{0.003 * np.sin(a / 7)}" for a in x))
    with pytest.warns(UserWarning, match=r"covers 5.00 s at 20 m/s, less than episode_seconds=10"):
        env = make(track=str(path), speed=20.0)  # read, and checked, when the env is made
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0)
        env.reset(seed=1)  # once per env and profile, not at every episode
        make(track=str(path), speed=20.0, episode_seconds=5.0).reset(seed=0)
    with pytest.warns(UserWarning, match="holds its last value") as caught:
        envs = gym.make_vec("QuarterBogie-v0", num_envs=3, track=str(path), speed=20.0)
        envs.reset(seed=0)
    assert len(caught) == 1
    with pytest.warns(UserWarning, match="covers 2.50 s at 40 m/s"):  # another speed, at reset
        env.reset(seed=2, options={"speed": 40.0})
    with pytest.warns(UserWarning, match=r"the last 0.30 s of each episode the preview"):
        make(track=str(path), speed=20.0, episode_seconds=4.9, preview_seconds=0.4)
    malformed = tmp_path / "malformed.csv"
    malformed.write_text("distance,level\n0,0\n1,abc\n")
    with pytest.raises(ValueError, match=r"malformed.csv:3: expected numbers"):
        make(track=str(malformed))  # at make, not at the first reset


def test_a_profile_in_millimetres_is_flagged(tmp_path):
    """Levels in mm read as m rise 1000 times too steeply; the example section, in m,
    and a grade of 4 % are not flagged so (the grade is taken off, and said)."""
    x = np.arange(0, 310.0, 0.25)  # 10 s at 31 m/s
    level_mm = 3.0 * np.sin(x / 7)  # long waves: slopes up to 0.43 mm/m
    in_mm, graded = tmp_path / "in_mm.csv", tmp_path / "graded.csv"
    ProfileTrack(x, level_mm, speed=31.0).to_csv(in_mm)
    ProfileTrack(x, 0.04 * x + level_mm / 1000, speed=31.0).to_csv(graded)
    with (
        pytest.warns(UserWarning, match=r"in_mm.csv: the level changes by .* a slope of 0.4\d+; "),
        pytest.warns(RailEnvWarning, match=r"in_mm.csv: its mean gradient, -2.55 ‰"),  # 1000x
    ):
        make(track=str(in_mm), speed=31.0)
    # The hint's fix: the unit named in the header, the file read in metres, no warning.
    with pytest.warns(UserWarning, match=r"Name the unit in the header, 'level \[mm\]'"):
        make(track=str(in_mm), speed=31.0)
    named = tmp_path / "named.csv"
    named.write_text(in_mm.read_text().replace("distance,level", "distance,level [mm]", 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(track=str(named), speed=31.0).reset(seed=0)
        example = Path(__file__).resolve().parent.parent / "examples" / "fra4_synthetic_section.csv"
        make(track=str(example), speed=30.0).reset(seed=0)
    with pytest.warns(RailEnvWarning) as said:
        make(track=str(graded), speed=31.0).reset(seed=0)
    assert [str(w.message).split(": ", 1)[1][:26] for w in said] == ["its mean gradient, 40 ‰ (4"]


@pytest.mark.parametrize("grade", [0.001, 0.01, -0.025])
def test_a_line_s_grade_is_taken_off_a_measured_profile(tmp_path, grade):
    """At constant speed a constant grade carries no vertical acceleration: a measured
    section on a grade (and its datum, 120 m above sea level) rides as the section
    without it. Kept, the bogie started at rest on a track rising under it, and 1 %
    read a passive bogie's a_w 0.229 m/s² as 0.418 at 20 m/s."""
    shipped = Path(__file__).resolve().parent.parent / "examples" / "fra4_synthetic_section.csv"
    flat = ProfileTrack.from_csv(shipped, speed=20.0)
    x = flat.distance - flat.distance[0]
    own = np.polyfit(x, flat.levels, 1)[0]  # the section's own trend, -0.02 ‰: kept as read
    level = flat.levels - own * x  # the section about its own mean line (NumPy's fit)
    section, graded = tmp_path / "section.csv", tmp_path / "graded.csv"
    ProfileTrack(flat.distance, level, speed=20.0).to_csv(section)
    levels = 120.0 + grade * x + level
    ProfileTrack(flat.distance, levels, speed=20.0).to_csv(graded)

    def a_w(path):
        env = make(track=str(path), speed=20.0, episode_seconds=10.0)
        env.reset(seed=0)
        done = False
        while not done:
            *_, terminated, truncated, info = env.step(np.zeros(1))
            done = terminated or truncated
        return info["episode_weighted_rms_accel"]

    with pytest.warns(RailEnvWarning, match=f"its mean gradient, {1e3 * grade:.3g} ‰"):
        on_grade = a_w(graded)
    assert on_grade == pytest.approx(a_w(section), rel=1e-9)
    kept = ProfileTrack.from_csv(graded, speed=20.0)  # the reader itself keeps the file's levels
    assert kept.levels.tolist() == ProfileTrack.from_csv(graded, 20.0).levels.tolist()
    np.testing.assert_allclose(kept.levels, levels, rtol=0, atol=1e-12)


def test_info_and_reward():
    env = make(placement="both", actuator="lag", track="random")
    _, info = env.reset(seed=1)
    assert set(info["params"]) >= {"coach_mass", "contact_stiffness"}
    _, reward, _, _, info = env.step(np.array([0.3, -0.2]))
    assert isinstance(reward, float)
    assert info["state"].shape == (6,) and info["accel"].shape == (3,)
    assert info["force"].shape == (2,) and isinstance(info["track"], float)
    assert info["time"] == pytest.approx(0.01)
    assert list(info["reward_terms"]) == list(TERMS)
    w = env.unwrapped.config.reward_weights
    expected = -sum(getattr(w, k) * v for k, v in info["reward_terms"].items())
    assert reward == pytest.approx(expected)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_reward_terms_have_their_physical_meaning(weighting):
    env = make(
        track="random", speed=30.0, spectrum="fra4", episode_seconds=10.0, weighting=weighting
    )
    env.reset(seed=5)
    coach_accel, comfort, wheel = [], [], []
    truncated = False
    while not truncated:
        _, _, _, truncated, info = env.step(np.zeros(1))
        coach_accel.append(info["accel"][0])
        comfort.append(info["reward_terms"]["comfort"])
        k3 = env.unwrapped.system.params.contact_stiffness
        wheel.append(k3 * (info["track"] - info["state"][2]))
        static = env.unwrapped.system.params.static_wheel_load
        assert info["reward_terms"]["wheel_load"] == pytest.approx(
            (wheel[-1] / (0.05 * static)) ** 2, rel=1e-9
        )
    from rail_env.comfort import weighted_rms

    # the streaming comfort term's mean equals (weighted RMS / 0.3)^2 of the recorded accel
    a_w = weighted_rms(np.array(coach_accel), 100.0, weighting)
    assert np.sqrt(np.mean(comfort)) * 0.3 == pytest.approx(a_w, rel=0.03)
    # passive on a typical track: order 1
    assert 0.3 < np.mean(comfort) < 3.0


@pytest.mark.parametrize(
    "track",
    [{"track": "random"}, {"track": "bump", "bump_height": 0.1, "bump_length": 3.0}],
    ids=["random", "on-the-stops"],
)
def test_each_reward_term_is_the_docstring_s_formula(track):
    """rail_env.reward's table, written out from the step's info in SI units: the
    clearances 40 / 25 mm and the 12 kN force limit of the default bogie, Table I's
    weight, and the stops' penetration beyond the clearances; the reward, the terms
    under the env docstring's default weights."""
    env = make(placement="both", actuator="lag", speed=30.0, **track)
    env.reset(seed=0)
    env.action_space.seed(0)
    weight = (M1 + M2 + M3) * 9.81  # N
    on_stops = 0
    for _ in range(150):
        _, reward, _, _, info = env.step(env.action_space.sample())
        u, terms = info["state"], info["reward_terms"]
        strokes = np.array([u[0] - u[1], u[1] - u[2]])
        beyond = np.maximum(np.abs(strokes) - [0.040, 0.025], 0.0)
        expected = {
            "comfort": (info["weighted_accel"] / 0.3) ** 2,
            "secondary_stroke": (strokes[0] / (0.040 / 50)) ** 2,
            "primary_stroke": (strokes[1] / (0.025 / 50)) ** 2,
            "effort": np.mean((info["force"] / 3000.0) ** 2),
            "wheel_load": (K3 * (info["track"] - u[2]) / (0.05 * weight)) ** 2,
            "bump_stop": np.sum((beyond / 0.001) ** 2),
        }
        for name, value in expected.items():
            assert terms[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
        # the class docstring's default weights, typed in
        weights = {"comfort": 1.0, "secondary_stroke": 0.01, "primary_stroke": 0.01}
        weights |= {"effort": 0.02, "wheel_load": 0.05, "bump_stop": 10.0}
        total = -sum(weights[name] * value for name, value in expected.items())
        assert reward == pytest.approx(total, rel=1e-9, abs=1e-12)
        on_stops += terms["bump_stop"] > 0
    assert (on_stops > 0) == (track["track"] == "bump")


def test_zero_action_ideal_is_passive_and_actions_are_clipped():
    env = make(track="random")
    a, _ = rollout(env, 0, 30, np.full((30, 1), 7.0))
    b, _ = rollout(env, 0, 30, np.full((30, 1), 1.0))
    np.testing.assert_array_equal(a, b)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-3.0]))
    assert info["force"][0] == pytest.approx(-env.unwrapped.config.limits.secondary_force_max)


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan]), "finite"),
        (np.array([np.inf]), "finite"),
        (np.zeros(2), r"shape \(1,\)"),
        ("up", "number"),
        ([[0.1], [0.2, 0.3]], r"action must be 1 number\(s\), got"),  # ragged: not NumPy's
        (True, "booleans"),  # a discrete agent's: ran as the full command
        (np.array([False]), "booleans"),
    ],
)
def test_bad_actions(action, match):
    env = make().unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"placement": "roof"}, r"unknown placement 'roof'.*'secondary', 'primary', 'both'"),
        ({"actuator": "magnet"}, r"unknown actuator 'magnet'.*'ideal', 'lag', 'hydraulic'"),
        ({"track": "cobbles"}, r"unknown track 'cobbles'.*'step', 'bump', 'random', 'mixed'"),
        ({"spectrum": "fra9"}, r"unknown spectrum 'fra9'.*'fra1'"),
        ({"observation": "camera"}, r"unknown observation 'camera'.*'sensors', 'full'"),
        # a choice spelt another way is named (case, "-", "_" and spaces aside), and a
        # spectrum given for the track is told apart from the track it would draw
        (
            {"weighting": "wb"},
            r"valid weightings: \['Wk', 'Wb', 'Sperling'\] \(did you mean 'Wb'\?\)$",
        ),
        ({"spectrum": "German_High"}, r"\(did you mean 'german-high'\?\)$"),
        ({"placement": "Secondary"}, r"\(did you mean 'secondary'\?\)$"),
        ({"actuator": "hydraulik"}, r"\(did you mean 'hydraulic'\?\)$"),
        ({"observation": "Full"}, r"\(did you mean 'full'\?\)$"),
        ({"track": "Random"}, r"\(did you mean 'random'\?\)$"),
        (
            {"track": "FRA-4"},
            r"'FRA-4' is a spectrum: a random track of it is track='random', spectrum='fra4'\)$",
        ),
        ({"dt": 0.0}, "dt must be"),
        ({"dt": -0.01}, "dt must be"),
        ({"dt": 5.0}, r"dt must be at most 0.1 s \(control at 10 Hz or faster"),
        ({"substeps": 10**6}, r"1,000,000 sub-steps per control step .* more than the 1000"),
        ({"speed": -5.0}, "speed must be > 0"),
        ({"episode_seconds": 0.0}, "episode_seconds must be"),
        ({"episode_seconds": True}, "episode_seconds must be a finite number"),  # ran 1 s
        ({"dt": True}, "dt must be a finite number"),
        ({"speed": True}, "speed must be a finite number, got True"),  # ran at 1 m/s
        ({"reward_weights": {"comfort": True}}, "comfort must be a finite number >= 0"),
        ({"actuator": "lag", "actuator_options": {"time_constant": True}}, "time_constant must"),
        ({"track": "missing.csv"}, "'missing.csv' does not exist in the current folder, /"),
        ({"reward_weights": {"comfrt": 1.0}}, r"\('comfrt': did you mean 'comfort'\?\)"),
        ({"reward_weights": {"comfort": -1.0}}, "must be a finite number >= 0"),
        ({"substeps": 2}, "too long for the fastest eigenvalue"),
        (
            {"actuator": "lag", "actuator_options": {"tau": 0.01}},
            r"unknown option\(s\) \['tau'\] for the 'lag' actuator; valid options: "
            r"\['time_constant'\]",
        ),
        ({"actuator_options": {"time_constant": 0.01}}, r"'ideal' actuator; it takes none"),
        (
            {"actuator": "hydraulic", "actuator_options": {"supply_pressure_pa": 1e7}},
            r"\['supply_pressure_pa'\] \('supply_pressure_pa': did you mean 'supply_pressure'\?\)",
        ),
        (
            {"sensor_noise": {"coach_acceleration": 0.1}},
            r"\('coach_acceleration': did you mean 'coach_accel'\?\); the measured entries",
        ),
        ({"actuator": "lag", "actuator_options": {"time_constant": -1.0}}, "time_constant must"),
        ({"bump_stops": "no"}, "bump_stops must be True or False, got 'no'"),
        ({"randomize_params": 1}, "randomize_params must be True or False, got 1"),
        # A `mixed` track draws a random one at some resets: refused at once. At its top
        # speed, 45 m/s, an FRA track (wavelengths from 1.524 m) is sampled every 1.524/20 m.
        (
            {"episode_seconds": 1e6},
            f"needs {2 * math.ceil(45 * (1e6 + 0.01) / (1.524 / 20) / 2):,} points, "
            "more than the 50,000,000",
        ),
        ({"track": "random", "episode_seconds": 2e5}, r"random profile of 6e\+06 m"),
        (
            {"track": "random", "speed": 300.0},  # km/h for m/s
            r"speed is in m/s, at most 160 \(576 km/h, about the wheel-rail speed record\); "
            r"got 300 m/s \(1080 km/h\); 300 km/h is 83.33 m/s",
        ),
    ],
)
def test_bad_kwargs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_a_speed_faster_than_any_icf_coach_runs_is_warned_of_as_likely_km_h():
    """100 km/h typed for m/s runs 3.6 times too fast: above 250 km/h a warning says
    what the speed is in km/h and what the number would be in m/s."""
    with pytest.warns(UserWarning, match=r"speed 100 m/s is 360 km/h, .* 100 km/h would be 27.78"):
        make(track="random", speed=100.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(track="random", speed=69.0)  # 248 km/h: no warning


@pytest.mark.parametrize(
    ("kw", "said"),
    [
        ({"track": "bump", "bump_height": 10.0}, "bump_height 10 m: it is in m, and a dip"),
        ({"track": "bump", "bump_height": -15.0}, "-15 mm would be -0.015"),
        ({"track": "step", "step_amplitude": 10.0}, "the paper's unit step is 1 m; 10 mm"),
        ({"preview_seconds": 0.5, "preview_error": 2.0}, "preview_error=2 m RMS: it is in m"),
        ({"preview_seconds": 0.5, "preview_offset": 500.0}, "500 mm would be 0.5 (a position"),
    ],
)
def test_a_height_in_mm_given_for_m_is_said(kw, said):
    """10 (mm) given for a bump's or step's height in m made a 10-m bump, silently: the
    coach at 2,100 m/s². The paper's unit step, 1 m, and the defaults are not warned;
    nor is a preview's error of millimetres and metres, only one in mm given for m."""
    from rail_env.user_warnings import UnitWarning

    with pytest.warns(UnitWarning, match=re.escape(said)):
        make(**kw).reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(track="step", step_amplitude=1.0, step_time=0.0).reset(seed=0)
        make(track="bump", bump_height=-0.02).reset(seed=0)
        make(track="mixed").reset(seed=0)
        make(preview_seconds=0.5, preview_error=0.002, preview_offset=2.0).reset(seed=0)


@needs_sb3
def test_a_warning_names_the_line_of_the_user_s_that_asked():
    """The km/h warning (and the others of rail_env and agents) names the user's line, the
    ``gym.make`` or ``reset`` that gave the value, not one of ``dataclasses.py`` or of
    Gymnasium's registration; its category tells a unit from other warnings."""

    from rail_env.envs import QuarterBogieSB3VecEnv
    from rail_env.user_warnings import RailEnvWarning, UnitWarning

    def line_of(call):  # the warnings of the call: each names the line of the lambda
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            call()
        assert caught, "no warning"
        lambda_line = (call.__code__.co_filename, call.__code__.co_firstlineno)
        assert {(w.filename, w.lineno) for w in caught} == {lambda_line}
        return caught

    kw = {"track": "random", "speed": 100.0, "episode_seconds": 0.5}
    for make_it in (
        lambda: gym.make("QuarterBogie-v0", **kw),
        lambda: gym.make_vec("QuarterBogie-v0", num_envs=2, **kw),
        lambda: QuarterBogieSB3VecEnv(2, **kw),
    ):
        assert all(w.category is UnitWarning for w in line_of(make_it))
    env = gym.make("QuarterBogie-v0", episode_seconds=0.5)
    caught = line_of(lambda: env.reset(seed=0, options={"track": "step", "step_time": 500}))
    assert "step_time=500 s comes after the episode's end" in str(caught[0].message)
    from agents import make_controller

    sperling = gym.make("QuarterBogie-v0", weighting="Sperling")  # the gains are Wk's
    (caught,) = line_of(lambda: make_controller("pid", sperling))
    assert "the pid gains of" in str(caught.message) and "tuned for another env" in str(
        caught.message
    )
    assert issubclass(caught.category, RailEnvWarning) and caught.category is not UnitWarning


@needs_sb3
def test_numpy_scalars_are_the_numbers_they_hold():
    """A sweep's values (np.arange gives np.int64, a float32 array np.float32) were
    refused as "must be a finite number"; they run as the Python numbers, in double
    precision, and the batch takes np.int64 envs."""
    from rail_env.envs import QuarterBogieSB3VecEnv, QuarterBogieVectorEnv

    python = {"track": "random", "speed": 25, "episode_seconds": 0.5, "dt": 0.005}
    python |= {"reward_weights": {"effort": 0.5}, "bump_stops": False, "sensor_noise": 0.01}
    sweep = {k: v if isinstance(v, str) else np.array(v)[()] for k, v in python.items()}
    sweep |= {"dt": np.float32(0.005), "reward_weights": {"effort": np.float32(0.5)}}
    assert type(sweep["speed"]) is np.int64 and type(sweep["bump_stops"]) is np.bool_
    runs = []
    for kw in (python, {**python, "dt": float(np.float32(0.005))}, sweep):
        env = make(**kw)
        obs, _ = env.reset(seed=3)
        rows = [obs]
        for k in range(20):
            obs, reward, *_ = env.step(np.full(1, np.sin(k), dtype=np.float32))
            rows.append(np.append(obs, reward))
        runs.append((env.unwrapped.config, np.concatenate(rows)))
    config, trajectory = runs[2]
    assert type(config.dt) is float and type(config.track_options.speed) is int
    assert config.dt == float(np.float32(0.005)) and config.reward_weights.effort == 0.5
    assert np.array_equal(trajectory, runs[1][1])  # float32's dt, in double precision
    assert not np.array_equal(trajectory, runs[0][1])  # 0.005 itself is another dt
    for face in (QuarterBogieVectorEnv, QuarterBogieSB3VecEnv):
        batch = face(num_envs=np.int64(3), episode_seconds=0.1)
        assert type(batch.num_envs) is int and batch.num_envs == 3
    sb3, twin = (QuarterBogieSB3VecEnv(num_envs=2, track="random") for _ in range(2))
    sb3.seed(np.int64(4))  # "Seed must be a python integer", from Gymnasium, before
    twin.seed(4)
    assert np.array_equal(sb3.reset(), twin.reset())
    single, twin = make(track="random"), make(track="random")
    assert np.array_equal(single.reset(seed=np.int64(4))[0], twin.reset(seed=4)[0])
    with pytest.raises(gym.error.Error, match="Seed must be greater or equal to zero"):
        single.reset(seed=np.int64(-1))  # Gymnasium's message for a negative one, as ever
    for flag in (True, np.bool_(True)):  # seeded as 1, before (Gymnasium takes a bool)
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            single.reset(seed=flag)
    env = make(track="step")  # and in reset options, as in the env's arguments
    _, numpy_info = env.reset(seed=0, options={"step_amplitude": np.float32(0.5)})
    _, python_info = env.reset(seed=0, options={"step_amplitude": float(np.float32(0.5))})
    assert numpy_info["scenario"] == python_info["scenario"]
    assert type(numpy_info["scenario"]["amplitude"]) is float


def test_bad_reset_options():
    env = make()
    with pytest.raises(ValueError, match=r"reset options must be a dict such as .*got 'step'"):
        env.reset(seed=0, options="step")
    # a bad reset leaves the env as it was: its generator was reseeded before the failure,
    # so the next reset without a seed drew another track than the env's own next one
    failed, twin = (make(track="mixed").unwrapped for _ in range(2))
    for e in (failed, twin):
        e.reset(seed=1)
    with pytest.raises(ValueError, match="unknown track 'cobbles'"):
        failed.reset(seed=0, options={"track": "cobbles"})
    for _ in range(3):
        assert failed.reset()[1]["scenario"] == twin.reset()[1]["scenario"]
    # a seed, or an env argument, among the options: where it goes instead
    with pytest.raises(ValueError, match=r"\['seed'\]; valid .*reset\(seed=..., options=...\)$"):
        env.reset(options={"track": "random", "seed": 3})  # not "did you mean 'speed'?"
    with pytest.raises(ValueError, match=r"\['params'\]; valid .*fixed when it is made$"):
        env.reset(options={"params": {"coach_mass": 12000.0}})


def test_bad_render_mode():
    from rail_env.envs import QuarterBogieEnv

    with pytest.raises(ValueError, match="unknown render_mode 'ansi'"):
        QuarterBogieEnv(render_mode="ansi")


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_step_or_render_before_reset_asks_for_reset(actuator):
    from gymnasium.error import ResetNeeded

    from rail_env.envs import QuarterBogieEnv, QuarterBogieVectorEnv

    env = QuarterBogieEnv(render_mode="rgb_array", actuator=actuator)  # no OrderEnforcing
    with pytest.raises(ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(1, np.float32))
    with pytest.raises(ResetNeeded, match=r"call reset\(\) before render\(\)"):
        env.render()
    vec = QuarterBogieVectorEnv(2, actuator=actuator)
    with pytest.raises(ResetNeeded, match=r"call reset\(\) before step\(\)"):
        vec.step(np.zeros((2, 1), np.float32))
    vec.reset(seed=0)
    vec.step(np.zeros((2, 1), np.float32))  # then it runs


@pytest.mark.parametrize(("dt", "seconds", "steps"), [(0.003, 0.1, 33), (0.004, 0.1, 25)])
def test_an_episode_is_the_nearest_whole_number_of_control_steps(dt, seconds, steps):
    env = make(track="step", step_time=0.0, dt=dt, episode_seconds=seconds)
    env.reset(seed=0)
    truncated = [env.step(np.zeros(1, np.float32))[3] for _ in range(steps)]
    assert truncated == [False] * (steps - 1) + [True]
    assert env.unwrapped.sim.time[0] == pytest.approx(steps * dt)  # 0.099 s at dt=0.003


def test_a_step_after_the_time_limit_warns_once():
    env = make(track="step", step_time=0.0, episode_seconds=0.03)
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        truncated = [env.step(np.zeros(1, np.float32))[3] for _ in range(6)]
    assert truncated == [False, False, True, True, True, True]
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "after the episode was truncated" in messages[0]
    env.reset(seed=0)  # a new episode: silent again until its own end
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            env.step(np.zeros(1, np.float32))
    assert not caught


def test_a_step_or_bump_the_episode_never_reaches_warns():
    """step_time=500 meant as ms, say: the episode would run on a level track."""
    env = make(track="step", step_time=500.0)
    with pytest.warns(UserWarning, match=r"step_time=500 s comes after the episode's end"):
        env.reset(seed=0)
    env = make(track="bump", speed=0.1)  # 2 m at 0.1 m/s: 20 s of bump in a 10-s episode
    with pytest.warns(UserWarning, match=r"the bump of 2 m at 0.1 m/s ends at 20.5 s"):
        env.reset(seed=0)
    # The end named is the last control step's: 0.77 s at 20 ms is 38 steps, 0.76 s.
    env = make(track="bump", episode_seconds=0.5)
    with pytest.warns(UserWarning, match=r"ends at 0.567 s, after the episode's end \(0.5 s\)"):
        env.reset(seed=0)
    env = make(track="step", step_time=0.765, episode_seconds=0.77, dt=0.02)
    with pytest.warns(UserWarning, match=r"comes after the episode's end \(0.76 s\)"):
        env.reset(seed=0)
    assert env.unwrapped.config.max_steps == 38
    with warnings.catch_warnings():  # inside the episode, and drawn by mixed: silent
        warnings.simplefilter("error")
        make(track="step", step_time=9.0).reset(seed=0)
        make(track="step", step_time=0.755, episode_seconds=0.77, dt=0.02).reset(seed=0)
        mixed = make(track="mixed", episode_seconds=0.3)
        for seed in range(20):
            mixed.reset(seed=seed)


def test_unknown_kwarg():
    with pytest.raises(TypeError, match=r"unknown argument\(s\) \['colour'\]; valid"):
        make(colour="red")  # near no valid name: no guess
    with pytest.raises(
        TypeError,
        match=r"unknown argument\(s\) \['placment', 'spead'\] \('placment': did you mean "
        r"'placement'\?, 'spead': did you mean 'speed'\?\); valid arguments: \['actuator',",
    ):
        make(placment="both", spead=30.0)


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])  # fast path, compiled RK4
@pytest.mark.parametrize("entry", [1, -1])  # frame position; last state (servo pressure)
def test_non_finite_state_is_an_error(actuator, entry):
    env = make(actuator=actuator).unwrapped
    env.reset(seed=0)
    n = env.sim.system.n_states
    env.sim.state[0, entry % n] = np.nan
    with pytest.raises(FloatingPointError, match="non-finite bogie state"):
        env.step(np.zeros(1))
    # The same in a batch (with hydraulics, its vector-lane kernel), naming the env.
    envs = rail_env.envs.QuarterBogieVectorEnv(num_envs=10, actuator=actuator)
    envs.reset(seed=0)
    envs.sim.state[3, entry % n] = np.nan
    with pytest.raises(FloatingPointError, match=r"non-finite bogie state in env\(s\) \[3\]"):
        envs.step(np.zeros((10, 1)))


def test_randomize_params():
    env = make(randomize_params=True, track="random")
    masses = []
    for seed in range(5):
        _, info = env.reset(seed=seed)
        masses.append(info["params"]["coach_mass"])
        k = info["params"]["secondary_stiffness"]
        assert 0.9 * 5.8e6 <= k <= 1.1 * 5.8e6
        env.step(np.zeros(1))
    assert all(6800.0 <= m <= 9200.0 for m in masses)  # the paper's 8 t, tare to laden
    assert len(set(masses)) == 5
    _, again = env.reset(seed=2)
    assert again["params"]["coach_mass"] == masses[2]
    assert env.unwrapped.system.params.coach_mass == masses[2]


def test_randomize_params_spans_its_documented_ranges():
    """Over 300 draws the coach mass covers tare to laden (6.8-9.2 t) and every spring
    and damper, the contact spring included, +-10 % of Table I's, each drawn apart."""
    env = make(randomize_params=True, track="step")
    table = BogieParams()
    drawn = [env.reset(seed=seed)[1]["params"] for seed in range(300)]
    mass = np.array([d["coach_mass"] for d in drawn])
    assert 6800.0 <= mass.min() < 6900.0 and 9100.0 < mass.max() <= 9200.0
    names = [
        f"{part}_{kind}"
        for part in ("secondary", "primary")
        for kind in ("stiffness", "damping")
    ] + ["contact_stiffness"]  # fmt: skip
    factors = np.array([[d[name] / getattr(table, name) for name in names] for d in drawn])
    assert np.all((factors >= 0.9) & (factors <= 1.1))
    assert np.all(factors.min(axis=0) < 0.91) and np.all(factors.max(axis=0) > 1.09)
    assert np.abs(np.corrcoef(np.column_stack([mass, factors]).T) - np.eye(6)).max() < 0.2
    for name in ("frame_mass", "wheelset_mass"):  # not drawn
        assert {d[name] for d in drawn} == {getattr(table, name)}


def test_track_options_a_mixed_track_draws_over_are_warned_of_once():
    """spectrum= and speed= with the default track, mixed, would run none of its episodes
    on them: said once, at the first reset that draws; a reset asking for a random track
    runs on them, as evaluations ask."""
    env = make(spectrum="fra1", speed=50.0)  # track: mixed, the default
    with pytest.warns(
        RailEnvWarning, match=r"spectrum='fra1', speed=50.0 with track='mixed'.*track='random'"
    ):
        env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=1)  # once
        asked = make(spectrum="fra1", speed=50.0)
        _, info = asked.reset(seed=0, options={"track": "random"})
        assert info["scenario"] == {"kind": "random", "spectrum": "fra1", "speed": 50.0}
        make(track="random", spectrum="fra1", speed=50.0).reset(seed=0)
        make(spectrum="fra4", speed=30.0).reset(seed=0)  # the defaults: nothing overridden
        make(profile_start=100.0).reset(seed=0)  # a mixed track draws no profile start
    vector = gym.make_vec("QuarterBogie-v0", num_envs=4, step_amplitude=0.02)
    with pytest.warns(RailEnvWarning, match=r"step_amplitude=0.02 with track='mixed'") as said:
        vector.reset(seed=0)
    assert len(said) == 1


def test_a_step_s_or_bump_s_options_on_another_track_are_warned_of():
    """bump_height= with track='random' (or a profile) runs no bump: said when the env
    is made, once for the batch, and the bump a reset asks for has it (bump_length=5.0
    on the profile's env). A step's
    or bump's own options, and spectrum= and speed= (which also set LQG's track model)
    with a step, are not."""
    example = Path(__file__).parents[1] / "examples" / "fra4_synthetic_section.csv"
    cases = [
        ({"track": "random", "bump_height": 0.02}, r"bump_height=0.02 with track='random'"),
        (
            {"track": "bump", "step_amplitude": 0.02, "step_time": 1.0},
            r"step_amplitude=0.02, step_time=1.0 with track='bump': they shape the step",
        ),
        ({"track": str(example), "bump_length": 5.0}, r"bump_length=5.0 with track='.*csv'"),
    ]
    for kw, match in cases:
        with pytest.warns(RailEnvWarning, match=match):
            env = make(**kw)
    _, info = env.reset(seed=0, options={"track": "bump"})
    assert info["scenario"]["length"] == 5.0
    with pytest.warns(RailEnvWarning, match=r"bump_height=0.02 with track='step'") as said:
        gym.make_vec("QuarterBogie-v0", num_envs=4, track="step", bump_height=0.02)
    assert len(said) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(track="step", step_amplitude=0.02, step_time=1.0)
        make(track="bump", bump_height=0.02, bump_length=5.0, speed=20.0)
        make(track="step", spectrum="fra3", speed=40.0)
        make(track="random", step_amplitude=0.01)  # the default


def test_a_reset_s_options_its_track_does_not_use_are_warned_of():
    """reset(options={"track": "random", "bump_height": 0.1}) ran the random track with
    no word of the bump's option, as the env's arguments are warned of when it is made.
    A spectrum off a random track and a speed with a step are unused too (LQG's model is
    the env's, not a reset's). A reset's options that shape its own track, and any with
    a mixed track (its draw replaces them, said once), are not; nor is the env's own
    step option on a bump."""
    example = Path(__file__).parents[1] / "examples" / "fra4_synthetic_section.csv"
    with pytest.warns(RailEnvWarning, match="step_amplitude=0.02 with track='random'"):
        env = make(track="random", step_amplitude=0.02)
    cases = [
        (
            {"track": "random", "bump_height": np.float64(0.1)},
            r"option bump_height=0\.1 \(of bump tracks\) with",
        ),
        (
            {"bump_length": 5.0, "step_time": 1.0, "profile_start": 50.0, "speed": 20.0},
            r"options step_time=1.0 \(of step tracks\), bump_length=5.0 \(of bump tracks\), "
            r"profile_start=50.0 \(of measured profile \(track='section.csv'\) tracks\) with "
            r"track='random': this reset's track does not use them",
        ),
        (
            {"track": "step", "bump_height": 0.1},
            r"bump_height=0.1 \(of bump tracks\) with track='step'",
        ),
        (
            {"track": str(example), "step_time": 1.0},
            r"step_time=1.0 \(of step tracks\) with track='.*csv'",
        ),
        (
            {"track": "step", "spectrum": "fra3", "speed": 40.0},
            r"options spectrum='fra3' \(of random tracks\), speed=40.0 \(of random, bump and "
            r"measured profile tracks\) with track='step'",
        ),
        (
            {"track": "bump", "spectrum": "fra3"},
            r"spectrum='fra3' \(of random tracks\) with track='bump'",
        ),
    ]
    for options, match in cases:
        with pytest.warns(RailEnvWarning, match=match) as said:
            env.reset(seed=0, options=options)
        assert len(said) == 1  # once a reset, not again in its check of the options
    vector = gym.make_vec("QuarterBogie-v0", num_envs=2, track="random")
    with pytest.warns(
        RailEnvWarning, match=r"bump_height=0.1 \(of bump tracks\) with track='step'"
    ):
        vector.reset(seed=0, options={"track": "step", "bump_height": 0.1})
    with pytest.warns(RailEnvWarning, match="bump_height=0.1 with track='mixed'") as said:
        env.reset(seed=0, options={"track": "mixed", "bump_height": 0.1})  # the draw's words
    assert not any("reset option" in str(w.message) for w in said)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0, options={"track": "bump", "bump_height": 0.1, "speed": 20.0})
        env.reset(seed=0, options={"track": "step", "step_time": 1.0, "step_amplitude": 0.02})
        env.reset(seed=0, options={"track": "random", "spectrum": "fra3", "speed": 40.0})
        env.reset(seed=0, options={"track": str(example), "speed": 20.0})
        env.reset(seed=0, options={"track": str(example), "profile_start": 50.0})
        env.reset(seed=0, options={"track": "bump"})  # the env's step_amplitude: said at make
        env.reset(seed=0)


def test_a_profile_start_on_a_track_that_is_no_profile_is_warned_of():
    """As train.py refuses --profile-start with random training tracks: it starts
    nothing. (Not with the default mixed track: an evaluation makes one with a run's
    profile_start and asks for each track, a profile among them, by reset options.)"""
    for start in (100.0, "random"):
        with pytest.warns(RailEnvWarning, match=rf"profile_start={start!r} with track='random'"):
            make(track="random", profile_start=start)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(track="random", profile_start=0.0)  # the default


def test_randomize_params_draws_around_the_given_bogie():
    """A 20-t coach on 14.5 MN/m springs is drawn tare to laden around its own mass (17-23
    t), not around the paper's 8 t, with the same fractions as the paper's bogie."""
    heavy = make(
        randomize_params=True,
        track="random",
        params=BogieParams(coach_mass=20000.0, secondary_stiffness=14.5e6),
    )
    paper = make(randomize_params=True, track="random")
    for seed in range(5):
        drawn = heavy.reset(seed=seed)[1]["params"]
        assert 17000.0 <= drawn["coach_mass"] <= 23000.0
        assert 0.9 * 14.5e6 <= drawn["secondary_stiffness"] <= 1.1 * 14.5e6
        assert heavy.unwrapped.system.params.coach_mass == drawn["coach_mass"]
        fraction = paper.reset(seed=seed)[1]["params"]["coach_mass"] / 8000.0
        assert drawn["coach_mass"] / 20000.0 == pytest.approx(fraction, rel=1e-12)


def test_bump_stop_contact_is_penalised_not_terminated():
    env = make(track="step", step_amplitude=0.05, step_time=0.1, episode_seconds=1.0)
    env.reset(seed=0)
    worst, contact = 0.0, 0.0
    truncated = False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.zeros(1))
        assert not terminated
        worst = max(worst, abs(info["state"][1] - info["state"][2]))
        contact = max(contact, info["reward_terms"]["bump_stop"])
    assert contact > 0.0
    free = make(
        track="step", step_amplitude=0.05, step_time=0.1, episode_seconds=1.0, bump_stops=False
    )
    free.reset(seed=0)
    free_worst = 0.0
    for _ in range(100):
        _, _, _, _, info = free.step(np.zeros(1))
        free_worst = max(free_worst, abs(info["state"][1] - info["state"][2]))
    assert worst < free_worst  # the stop limits the primary stroke


@pytest.mark.parametrize(
    "limits",
    [{}, {"secondary_clearance": 0.043, "primary_clearance": 0.02, "bump_stop_stiffness": 40e6}],
)
def test_bump_stop_contact_matches_an_independent_solution(limits):
    """A 50 mm step drives both suspensions past their clearances (secondary to 46 mm
    of 40, primary to 49 of 25): the env's ride against SciPy's DOP853 at 1e-12 on
    equations (1)-(3) with each stop written out here as a 58 MN/m spring beyond its
    clearance (the env's default stops and clearances). Measured: within 6.3e-5
    of each state's range at the default sub-step (plain RK4 across the stops' kinks;
    the solution's own error, against one that stops at each kink, 2e-11); 2 % on the
    stops' stiffness moves it by 5.9e-3. The same with clearances and a stiffness of
    the user's (``limits``)."""
    stiffness = limits.get("bump_stop_stiffness", 58e6)
    clearances = (limits.get("secondary_clearance", 0.040), limits.get("primary_clearance", 0.025))

    def rates(t, y, command, level):
        strokes = (y[0] - y[1], y[1] - y[2])
        pushes = [
            -stiffness * np.sign(s) * max(abs(s) - c, 0.0)
            for s, c in zip(strokes, clearances, strict=True)
        ]  # + pushes the masses apart, as the actuators' forces
        return bogie_rates(y, *pushes, level)

    commands = np.zeros((100, 2), np.float32)
    expected = solved_ride(rates, 6, commands, 0.05, 0.0123, [1e-13] * 3 + [1e-11] * 3)
    strokes = np.abs(expected[:, [0, 1]] - expected[:, [1, 2]]).max(axis=0)
    assert np.all(strokes > np.array(clearances) + 0.005)  # both stops well in play
    state, _ = open_loop_ride("ideal", commands, 0.05, 0.0123, limits=limits)
    assert_within(state, expected, 1.5e-4)


def test_render_keeps_the_paper_s_unit_step_in_the_picture():
    """The paper's 1 m step, ten times enlarged as a 10 mm one is, drew the coach and
    frame metres off the picture. Drawn at a quarter of its size, the whole coach is in
    the frame, as it is after a 10 mm step."""
    import matplotlib.colors as mcolors

    from rail_env.envs.render import COACH_COLOR

    coach = np.round(255 * np.array(mcolors.to_rgb(COACH_COLOR))).astype(int)

    def coach_pixels(amplitude):
        env = make(render_mode="rgb_array", track="step", step_amplitude=amplitude,
                   step_time=0.0, bump_stops=False)  # fmt: skip
        env.reset(seed=0)
        for _ in range(60):
            env.step(np.zeros(1))
        frame = env.render().astype(int)
        return int(np.all(np.abs(frame - coach) <= 2, axis=2).sum())

    small, paper = coach_pixels(0.01), coach_pixels(1.0)
    assert small > 10_000 and paper == pytest.approx(small, rel=0.02)


def test_render_rgb_array(tmp_path):
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3 and frame.std() > 0
    assert "rgb_array" in env.metadata["render_modes"]
    plain = make()
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode=.rgb_array"):  # as classic_control
        assert plain.render() is None

    def red(frame):  # the actuators and their force
        r, g, b = (frame[..., k].astype(int) for k in range(3))
        return int(np.sum((r > 150) & (g < 110) & (b < 110)))  # not the orange coach

    def at_rest(**kw):
        env = make(render_mode="rgb_array", **kw)
        env.reset(seed=0)
        return env.render()

    assert red(at_rest(placement="both")) > 1.5 * red(at_rest(placement="secondary")) > 0
    pushed = make(render_mode="rgb_array", track="step", step_time=5.0)
    pushed.reset(seed=0)
    pushed.step(np.ones(1))
    assert red(pushed.render()) > red(at_rest(track="step", step_time=5.0))  # the arrow
    # heights from the rail under the wheel: a section 6 mm up looks the same at rest
    frames = []
    for level in (0.0, 0.006):
        path = tmp_path / f"flat{level}.csv"
        path.write_text(f"distance,level\n0,{level}\n400,{level}\n")
        frames.append(at_rest(track=str(path)))
    np.testing.assert_array_equal(frames[0], frames[1])
    # the rail ahead of the wheel (to the right) shows a bump before the wheel meets it
    bumpy = make(render_mode="rgb_array", track="bump", bump_height=0.01, speed=30.0)
    bumpy.reset(seed=0)
    for _ in range(45):  # the bump starts at 0.5 s; 0.1 s of track either side is drawn
        bumpy.step(np.zeros(1))
    flat = at_rest(track="step", step_time=5.0)
    changed = np.any(bumpy.render() != flat, axis=2)[300:344]  # above the rail, below the wheel
    assert changed[:, 260:].any() and not changed[:, :140].any()


@pytest.mark.parametrize("actuator", ["ideal", "lag", "hydraulic"])
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_actions_keep_the_state_finite(actuator, data):
    env = make(placement="both", actuator=actuator, track="mixed", episode_seconds=0.5)
    seed = data.draw(st.integers(0, 2**31 - 1))
    env.reset(seed=seed)
    steps = env.unwrapped.config.max_steps
    actions = data.draw(
        st.lists(
            st.lists(st.floats(-1, 1, allow_nan=False), min_size=2, max_size=2),
            min_size=steps,
            max_size=steps,
        )
    )
    truncated = False
    for a in actions:
        obs, reward, _, truncated, info = env.step(np.array(a))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert np.all(np.isfinite(info["state"]))
    assert truncated


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_randomized_params_are_the_dynamics(actuator):
    """An episode with drawn parameters equals a plain env built with those parameters."""
    # a deterministic track: the drawn parameters consume the generator first
    kw = {"track": "step", "step_time": 0.1, "episode_seconds": 0.5, "actuator": actuator}
    env = make(randomize_params=True, **kw)
    _, info = env.reset(seed=11)
    # the same sub-step: a batch keeps the one derived for the nominal parameters
    substeps = env.unwrapped.sim.integrator.substeps
    plain = make(params=BogieParams(**info["params"]), substeps=substeps, **kw)
    plain.reset(seed=11)
    actions = np.random.default_rng(2).uniform(-1, 1, (50, 1))
    for a in actions:
        _, _, _, _, i1 = env.step(a)
        _, _, _, _, i2 = plain.step(a)
        np.testing.assert_allclose(i1["state"], i2["state"], rtol=1e-9, atol=1e-14)
    assert info["params"]["coach_mass"] != 8000.0


def write_profile(path, x, z):
    np.savetxt(path, np.c_[x, z], delimiter=",", header="distance,level", comments="")
    return str(path)


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_starts_at_rest_on_a_raised_profile(tmp_path, actuator):
    """A track 6 mm up from chainage 2000 m is no excitation: the bogie stands on it."""
    x = 2000.0 + np.arange(0.0, 400.0, 0.5)
    path = write_profile(tmp_path / "raised.csv", x, np.full(x.size, 0.006))
    env = make(track=path, speed=30.0, actuator=actuator, observation="full")
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, 0.0)
    np.testing.assert_allclose(info["state"], [0.006] * 3 + [0.0] * 3, rtol=0, atol=1e-15)
    for _ in range(200):
        obs, reward, _, _, info = env.step(np.zeros(1))
        assert info["track"] == 0.006
        np.testing.assert_allclose(info["state"][:3], 0.006, rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["accel"], 0.0, atol=1e-9)
        assert reward == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(obs, 0.0, atol=1e-6)


def test_a_profile_s_chainage_and_datum_change_nothing(tmp_path):
    """Translation invariance: the same section measured from chainage 777 m and 4 mm
    up gives the same motion, 4 mm up, as from 0 m and level 0."""
    rng = np.random.default_rng(4)
    x = np.arange(0.0, 320.0, 0.25)
    z = np.convolve(rng.normal(0, 1e-3, x.size), np.ones(40) / 40, mode="same")
    z -= z[0]
    here = write_profile(tmp_path / "here.csv", x, z)
    there = write_profile(tmp_path / "there.csv", x + 777.0, z + 0.004)
    actions = rng.uniform(-1, 1, (300, 1))
    runs = []
    for path in (here, there):
        env = make(track=path, speed=30.0)
        env.reset(seed=0)
        runs.append([env.step(a)[4] for a in actions])
    assert np.ptp([i["accel"][0] for i in runs[0]]) > 0.1  # a real excitation
    for a, b in zip(*runs, strict=True):
        np.testing.assert_allclose(b["state"][:3] - 0.004, a["state"][:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b["state"][3:], a["state"][3:], rtol=0, atol=1e-10)
        assert b["track"] - 0.004 == pytest.approx(a["track"], abs=1e-12)
        assert b["reward_terms"] == pytest.approx(a["reward_terms"], rel=1e-7, abs=1e-12)


@pytest.mark.parametrize("frequency", [2.0, 8.0, 25.0])
def test_sine_track_response_matches_the_frequency_response(tmp_path, frequency):
    """Steady state on a sinusoidal profile against (j w I - A)^-1 b of equations (1)-(3):
    checks the track sampling (1 ms, linear in between) at the frequencies that matter;
    with 5 ms samples the 25 Hz case errs by 5 %."""
    speed, amplitude = 20.0, 1e-3
    wavelength = speed / frequency
    x = np.arange(0.0, speed * 10.5, wavelength / 400)
    path = tmp_path / "sine.csv"
    np.savetxt(
        path,
        np.c_[x, amplitude * np.sin(2 * np.pi * x / wavelength)],
        delimiter=",",
        header="distance,level",
        comments="",
    )
    env = make(track=str(path), speed=speed, observation="full")
    env.reset(seed=0)
    times, states = [], []
    for _ in range(1000):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        times.append(info["time"])
        states.append(info["state"][:3])
    times, states = np.array(times), np.array(states)
    a, b = reference_matrices()
    omega = 2 * np.pi * frequency
    gain = np.linalg.solve(1j * omega * np.eye(6) - a, b)[:3]
    late = times >= 7.0  # the slowest mode (coach, zeta 0.13 at 1 Hz) has decayed
    exact = amplitude * np.imag(gain[None, :] * np.exp(1j * omega * times[late, None]))
    error = np.abs(states[late] - exact).max(axis=0)
    assert np.all(error <= 0.005 * amplitude * np.abs(gain))  # 2e-4 at 8 Hz, 2e-3 at 25


@needs_sb3
def test_the_gymnasium_envs_do_not_import_torch_or_scipy_signal():
    # Each costs 1.5-2.5 s of start-up in every process that makes an env.
    code = (
        "import sys, gymnasium as gym, numpy as np, rail_env\n"
        "env = gym.make('QuarterBogie-v0', track='random')\n"
        "env.reset(seed=0); env.step(np.zeros(1, np.float32))\n"
        "gym.make_vec('QuarterBogie-v0', num_envs=2).reset(seed=0)\n"
        "heavy = ('torch', 'stable_baselines3', 'scipy.signal', 'matplotlib')\n"
        "print([m for m in heavy if m in sys.modules])\n"
        "from rail_env.envs import QuarterBogieSB3VecEnv\n"
        "print(QuarterBogieSB3VecEnv.__module__, 'stable_baselines3' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["[]", "rail_env.envs.sb3_vector True"], out.stderr


def test_the_docstring_has_gymnasium_s_sections_and_every_argument():
    """The class docstring is the env's manual, as in Gymnasium's classic_control: its
    sections in their order, and each keyword argument the env takes in its Arguments
    (a new argument undocumented, or a documented one gone, fails here)."""
    import inspect

    from rail_env.envs.core import EnvConfig
    from rail_env.envs.quarter_bogie import QuarterBogieEnv

    doc = inspect.getdoc(QuarterBogieEnv) or ""
    sections = re.findall(r"^## (.+)$", doc, re.M)
    wanted = [
        "Description",
        "Action Space",
        "Observation Space",
        "Rewards",
        "Starting State",
        "Episode End",
        "Arguments",
    ]
    assert [s for s in sections if s in wanted] == wanted
    arguments = doc.split("## Arguments", 1)[1]
    documented = set(re.findall(r"``([a-z_]+)``", arguments))
    taken = {*EnvConfig.argument_names(), "render_mode"}
    assert taken - documented == set()
    listed = set(re.findall(r"^\* ``([a-z_]+)``", arguments, re.M))
    assert listed - taken == set()  # each bullet names an argument
