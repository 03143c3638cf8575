import json
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import scipy.linalg
from conftest import call_main

import agents.tune
import rail_env  # noqa: F401
from agents import (
    CONTROLLERS,
    LQRController,
    PassiveController,
    PIDController,
    SkyhookController,
    make_controller,
    observation_for,
)
from agents.base import load_gains
from agents.evaluation import evaluate
from agents.lqr import design_model, discrete_lqr
from agents.rollout import run_episodes
from rail_env.envs.core import EnvConfig
from rail_env.scenarios import eval_seeds

SECONDARY = {"placement": "secondary", "actuator": "ideal", "track": "random"}


def env_for(**kwargs):
    return gym.make("QuarterBogie-v0", **kwargs)


@pytest.mark.parametrize("placement", ["secondary", "primary", "both"])
@pytest.mark.parametrize("name", CONTROLLERS)
def test_interface_single_and_batched(name, placement):
    kw = {"placement": placement, "observation": observation_for(name)}
    env = env_for(**kw)
    ctrl = make_controller(name, env)
    obs, _ = env.reset(seed=0)
    action, state = ctrl.predict(obs)
    assert action.shape == env.action_space.shape and action.dtype == np.float32
    assert state is None
    batch = np.stack([obs, obs * 0.5, obs * 2.0])
    actions, _ = ctrl.predict(batch, episode_start=np.ones(3, dtype=bool))
    assert actions.shape == (3, *env.action_space.shape)
    assert np.all(np.abs(actions) <= 1.0)
    with pytest.raises(ValueError, match="expects observations of"):
        ctrl.predict(np.zeros(3))
    bad = batch.copy()
    bad[1, 0] = np.nan  # a failed sensor: refused, not turned into a NaN command
    with pytest.raises(ValueError, match=r"observation row\(s\) \[1\] are not finite"):
        ctrl.predict(bad)
    with pytest.raises(ValueError, match="expects numeric observations"):
        ctrl.predict("obs")
    with pytest.raises(ValueError, match="episode_start has 2 entries for 3 observation"):
        ctrl.predict(batch, episode_start=np.array([True, False]))


def test_pid_memory_resets_on_episode_start():
    env = env_for(track="random")
    pid = PIDController.from_env(env, gains={"secondary": {"kp": 1e3, "ki": 3e4, "kd": 50.0}})
    rng = np.random.default_rng(0)
    obs_seq = rng.normal(size=(20, 2, env.observation_space.shape[0]))
    for obs in obs_seq[:10]:
        pid.predict(obs)
    fresh = PIDController.from_env(env, gains=pid.gains_dict())
    out, _ = pid.predict(obs_seq[10], episode_start=np.array([True, False]))
    ref, _ = fresh.predict(obs_seq[10][:1])
    assert out[0] == pytest.approx(ref[0])  # row 0 forgot its past
    cont = PIDController.from_env(env, gains=pid.gains_dict())
    for obs in obs_seq[:10]:
        cont.predict(obs)
    assert out[1] == pytest.approx(cont.predict(obs_seq[10])[0][1])  # row 1 did not
    # one flag for the whole batch: every row forgets (it used to raise an IndexError)
    everyone, _ = cont.predict(obs_seq[11], episode_start=True)
    np.testing.assert_allclose(everyone, fresh.predict(obs_seq[11], episode_start=[1, 1])[0])


def test_pid_output_filter_is_a_first_order_low_pass_of_the_demand():
    """A constant error through kp alone: the force rises as 1 - exp(-t / tau), the
    exact step response of the low-pass sampled at the control instants."""
    env = env_for()
    tau, dt = 0.05, env.unwrapped.config.dt
    gains = {"secondary": {"kp": 1e3, "ki": 0.0, "kd": 0.0}, "output_filter": tau}
    pid = PIDController.from_env(env, gains=gains)
    plain = PIDController.from_env(env, gains={"secondary": gains["secondary"]})
    obs = np.zeros(env.observation_space.shape, np.float32)
    column = env.unwrapped.observation_layout.index("coach_accel")
    obs[column] = 1.0
    steady = plain.predict(obs)[0][0]  # the unfiltered demand: what the filter tends to
    assert steady != 0.0
    k = np.arange(1, 31)
    got = np.array([pid.predict(obs)[0][0] for _ in k])
    np.testing.assert_allclose(got, steady * (1 - np.exp(-k * dt / tau)), rtol=1e-5)
    # kept in gains_dict, so a gains file of it loads back the same controller
    again = PIDController.from_env(env, gains=pid.gains_dict())
    assert again.output_filter == tau and pid.gains_dict()["output_filter"] == tau
    assert "output_filter" not in plain.gains_dict()
    for bad in (0.0, -1.0, float("nan"), "fast"):
        with pytest.raises(ValueError, match="output_filter must be a time constant > 0 s"):
            PIDController.from_env(env, gains=gains, output_filter=bad)
    with pytest.raises(ValueError, match=r"\(and force_loop_gain, output_filter\); unknown"):
        PIDController.from_env(env, gains={**gains, "output_filtre": tau})


def test_skyhook_s_command_is_minus_c_sky_times_the_absolute_velocity_over_f_max():
    """Karnopp's law from the step's info: the secondary loop against the coach's
    absolute velocity, the primary one against the frame's, each force clipped to 12 kN
    and commanded as a fraction of it (ideal actuator)."""
    env = env_for(placement="both", track="random")
    sky = SkyhookController.from_env(env, gains={"secondary": 4e4, "primary": 3e5})
    env.reset(seed=2)
    env.action_space.seed(2)
    clipped = 0
    for _ in range(200):
        obs, _, _, _, info = env.step(env.action_space.sample())
        force = -np.array([4e4, 3e5]) * info["state"][[3, 4]]  # N: coach, frame velocity
        expected = np.clip(force, -12e3, 12e3) / 12e3
        np.testing.assert_allclose(sky.predict(obs)[0], expected, rtol=1e-5, atol=1e-6)
        clipped += int(np.sum(np.abs(force) > 12e3))
    assert clipped > 0  # the clip was exercised


def test_pid_s_command_is_its_docstring_s_discrete_law():
    """The PID written out from its docstring, one loop at a time in plain floats: e =
    -(coach or frame absolute acceleration), the derivative through a backward-Euler
    lag of 2 control periods (none at the first step), the integral leaking over 2 s
    and frozen while the demand saturates its way, the demand F / 12 kN clipped and
    low-passed over 30 ms."""
    env = env_for(placement="both", track="random")
    gains = {"secondary": (3e3, 3e5, 40.0), "primary": (800.0, 2e4, 5.0)}
    pid = PIDController.from_env(
        env,
        gains={loop: dict(zip(("kp", "ki", "kd"), g, strict=True)) for loop, g in gains.items()},
        output_filter=0.03,
    )
    dt, tau = 0.01, 0.02
    leak, keep = math.exp(-dt / 2.0), math.exp(-dt / 0.03)
    loops = [{"gains": gains["secondary"], "mass": 0}, {"gains": gains["primary"], "mass": 1}]
    for loop in loops:
        loop.update(previous=None, derivative=0.0, integral=0.0, output=0.0)
    env.reset(seed=4)
    env.action_space.seed(4)
    saturated = 0
    for _ in range(300):
        obs, _, _, _, info = env.step(env.action_space.sample())
        expected = []
        for loop in loops:
            kp, ki, kd = loop["gains"]
            error = -info["accel"][loop["mass"]]
            change = 0.0 if loop["previous"] is None else error - loop["previous"]
            loop["derivative"] = (tau * loop["derivative"] + change) / (tau + dt)
            loop["previous"] = error
            integral = leak * loop["integral"] + error * dt
            demand = (kp * error + ki * integral + kd * loop["derivative"]) / 12e3
            if not (abs(demand) > 1.0 and math.copysign(1, demand) == math.copysign(1, ki * error)):
                loop["integral"] = integral
            saturated += abs(demand) > 1.0
            loop["output"] = keep * loop["output"] + (1 - keep) * min(max(demand, -1.0), 1.0)
            expected.append(loop["output"])
        np.testing.assert_allclose(pid.predict(obs)[0], expected, rtol=1e-4, atol=1e-6)
    assert saturated > 0  # the clip and the anti-windup were exercised


def test_pid_is_skyhook_when_only_integral():
    """ki on the coach acceleration integrates to the coach velocity (skyhook)."""
    kw = {**SECONDARY, "episode_seconds": 2.0}
    pid = PIDController.from_env(
        env_for(**kw), gains={"secondary": {"kp": 0, "ki": 2e4, "kd": 0}}, integral_leak=1e9
    )
    sky = SkyhookController.from_env(env_for(**kw), gains={"secondary": 2e4})
    a = run_episodes(pid, kw, [3])
    b = run_episodes(sky, kw, [3])
    # The integral of sampled accelerations tracks the velocity to O(dt).
    assert a.weighted_rms_accel()[0] == pytest.approx(b.weighted_rms_accel()[0], rel=0.05)


@pytest.fixture(scope="module")
def held_out():
    seeds = eval_seeds(6)
    results = {}
    for name in ("passive", "pid", "skyhook"):
        results[name] = run_episodes(make_controller(name, env_for(**SECONDARY)), SECONDARY, seeds)
    full = {**SECONDARY, "observation": "full"}
    results["lqr"] = run_episodes(make_controller("lqr", env_for(**full)), full, seeds)
    return results


def test_tuned_baselines_beat_passive_within_the_stroke_limits(held_out):
    limits = EnvConfig().limits
    passive = held_out["passive"].weighted_rms_accel().mean()
    for name in ("pid", "skyhook", "lqr"):
        ep = held_out[name]
        assert ep.weighted_rms_accel().mean() < 0.9 * passive, name
        assert np.all(ep.max_strokes()[:, 0] < limits.secondary_clearance), name
        assert np.all(ep.max_strokes()[:, 1] < limits.primary_clearance), name
        assert ep.bump_stop_steps().sum() == 0, name


@pytest.fixture(scope="module")
def white_velocity_track(tmp_path_factory):
    """A random-walk profile: white track velocity, the disturbance LQR is optimal for."""
    rng = np.random.default_rng(0)
    x = np.arange(0.0, 400.0, 0.05)
    z = np.cumsum(rng.normal(size=x.size)) * 5e-5
    path = tmp_path_factory.mktemp("tracks") / "random_walk.csv"
    path.write_text(
        "distance,level\n" + "\n".join(f"{a},{b}" for a, b in zip(x, z - z[0], strict=True))
    )
    return str(path)


def test_lqr_has_the_lowest_cost_where_it_is_optimal(white_velocity_track):
    # Returns are comparable across observation modes: the reward does not depend on them.
    costs = {}
    for name in ("pid", "skyhook", "lqr"):
        kw = {"track": white_velocity_track, "speed": 30.0}
        kw["observation"] = observation_for(name)
        costs[name] = -run_episodes(make_controller(name, env_for(**kw)), kw, [0]).returns[0]
    assert costs["lqr"] < min(costs["pid"], costs["skyhook"]), costs


def test_lqr_beats_skyhook_on_real_spectra(held_out):
    # On FRA / German spectra (track velocity far from white) the tuned PID can beat LQR:
    # see LQRController's docstring. LQR still beats passive and skyhook.
    costs = {name: -held_out[name].returns.mean() for name in ("passive", "skyhook", "lqr")}
    assert costs["lqr"] < min(costs["passive"], costs["skyhook"]), costs


def test_lqr_gain_matches_scipy_riccati():
    m = design_model(EnvConfig(observation="full"))
    k, p = discrete_lqr(m.a, m.b, m.q, m.r, m.n)
    x = scipy.linalg.solve_discrete_are(m.a, m.b, m.q, m.r, s=m.n)
    k_ref = np.linalg.solve(m.r + m.b.T @ x @ m.b, m.b.T @ x @ m.a + m.n.T)
    np.testing.assert_allclose(k, k_ref, rtol=1e-6, atol=1e-9 * np.abs(k_ref).max())


def test_lqr_falls_back_to_the_reward_s_weights_where_the_shipped_ones_have_no_solution():
    """The primary hydraulic LQR's shipped weight_scale (below 1, tuned at 10 ms) leaves
    the cost indefinite at 5 ms: no stabilising Riccati solution. The controller then
    designs on the reward's own weights (a warning says so) rather than refusing, so an
    evaluation of a run at 5 ms still has its LQR; a weight the caller gives still
    raises."""
    env = env_for(placement="primary", actuator="hydraulic", dt=0.005, observation="full")
    m = design_model(env.unwrapped.config)
    shipped = load_gains("lqr", "primary", "hydraulic")
    assert shipped is not None and "dt" not in shipped["env"]  # tuned at the default, 10 ms
    scale = shipped["gains"]["weight_scale"]
    assert scale < 1.0 and EnvConfig().dt == 0.01
    with pytest.raises(ValueError, match="no stabilising LQR solution"):
        discrete_lqr(m.a, m.b, m.q, scale * m.r, m.n, scale=m.state_scale)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lqr = make_controller("lqr", env)
    messages = [str(w.message) for w in caught]  # the gains' own warning, then the fallback's
    assert len(messages) == 2 and "tuned for another env (dt 0.005 here" in messages[0]
    assert re.search(
        r"0\.0913, tuned for another env .* no stabilising solution on this", messages[1]
    )
    assert "uses weight_scale 1" in messages[1]
    assert lqr.weight_scale == 1.0
    k, p = lqr.gain, lqr.riccati
    assert np.abs(np.linalg.eigvals(m.a - m.b @ k)).max() < 1.0  # a stabilising gain
    # P solves the Riccati equation of the reward's weights (in the scaled states).
    d = m.state_scale
    a, b = m.a * d[None, :] / d[:, None], m.b / d[:, None]
    q, n, ps = m.q * np.outer(d, d), m.n * d[:, None], p * np.outer(d, d)
    cross = a.T @ ps @ b + n
    residual = a.T @ ps @ a - cross @ np.linalg.solve(m.r + b.T @ ps @ b, cross.T) + q - ps
    assert np.abs(residual).max() < 1e-8 * np.abs(ps).max()
    with pytest.raises(ValueError, match="no stabilising LQR solution"):
        LQRController.from_env(env, weight_scale=scale)


def test_scalar_lqr_known_answer():
    # x+ = a x + b u, cost q x² + r u²: P solves b² P² + (r - a² r - q b²) P - q r = 0.
    a, b, q, r = 1.2, 0.5, 2.0, 0.3
    k, p = discrete_lqr(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    coeffs = [b**2, r - a**2 * r - q * b**2, -q * r]
    p_ref = max(np.roots(coeffs).real)
    assert p[0, 0] == pytest.approx(p_ref)
    assert k[0, 0] == pytest.approx(a * b * p_ref / (r + b**2 * p_ref))


def test_lqr_cost_model_equals_the_env_reward():
    """On a level track, -reward = s'Qs + u'Ru + 2 s'Nu for the observed s and action u."""
    kw = {"observation": "full", "track": "step", "step_amplitude": 0.0, "bump_stops": False}
    env = env_for(**kw)
    model = design_model(env.unwrapped.config)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(30):
        u = rng.uniform(-0.3, 0.3, size=1)
        s = model.state_from_obs @ obs.astype(np.float64)
        predicted = s @ model.q @ s + u @ model.r @ u + 2 * s @ model.n @ u
        obs, reward, *_ = env.step(u)
        # the observation is float32: compare to its precision
        assert -reward == pytest.approx(predicted, rel=1e-4, abs=1e-9)


def test_lqr_needs_full_observation():
    with pytest.raises(ValueError, match="observation='full'"):
        LQRController.from_env(env_for())
    # and the PID reads an accelerometer, which the privileged state has not
    with pytest.raises(ValueError, match=r"reads \['coach_accel'\].*observation='sensors'"):
        PIDController.from_env(env_for(observation="full"))


def test_bad_controller_inputs():
    with pytest.raises(ValueError, match=r"unknown controller 'fuzzy'.*'passive', 'pid'"):
        make_controller("fuzzy", env_for())
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        PIDController.from_env(env_for(placement="both"), gains=np.ones((1, 3)))
    with pytest.raises(ValueError, match="missing"):
        PIDController.from_env(
            env_for(placement="both"), gains={"secondary": {"kp": 1, "ki": 1, "kd": 1}}
        )
    with pytest.raises(ValueError, match="needs 2 gain"):
        SkyhookController.from_env(env_for(placement="both"), gains=[1.0])
    with pytest.raises(ValueError, match=">= 0"):
        SkyhookController.from_env(env_for(), gains=[-1.0])
    with pytest.raises(TypeError, match="not a QuarterBogie env"):
        PassiveController.from_env(object())
    with pytest.raises(TypeError, match=r"not a QuarterBogie env: CartPoleEnv \(make one"):
        PassiveController.from_env(gym.make("CartPole-v1"))  # named inside its wrappers
    # An argument the controller does not take: every one named, with what it takes
    # (Python's own error named the first only)
    said = r"SkyhookController takes no argument\(s\) \['c_sky', 'z'\]; it takes \['gains', "
    with pytest.raises(TypeError, match=said + r"'force_loop_gain'\]"):
        make_controller("skyhook", env_for(), c_sky=1.0, z=2)
    with pytest.raises(TypeError, match=r"takes no argument\(s\) \['gains'\]; it takes none"):
        make_controller("passive", env_for(), gains=[1.0])
    one = {"kp": 1, "ki": 1, "kd": 1}
    with pytest.raises(ValueError, match=r"take the loops \['secondary'\].*unknown \['primary'\]"):
        PIDController.from_env(env_for(), gains={"secondary": one, "primary": one})  # ignored
    with pytest.raises(ValueError, match=r"'secondary' takes the gains .*unknown \['Kd'\]"):
        PIDController.from_env(env_for(), gains={"secondary": {**one, "Kd": 5}})
    with pytest.raises(ValueError, match=r"unknown \['c'\]"):
        SkyhookController.from_env(env_for(), gains={"secondary": 1.0, "c": 3.0})
    for scale in (0.0, -1.0, math.inf, math.nan, True):  # inf: no effort cost at all
        with pytest.raises(ValueError, match="weight_scale must be a finite number > 0"):
            make_controller("lqr", env_for(observation="full"), weight_scale=scale)
    # NumPy scalars are their numbers (refused as "must be a finite number", before)
    full = env_for(observation="full")
    for scale, same in ((np.float32(2.0), 2.0), (np.int64(3), 3)):
        a = make_controller("lqr", full, weight_scale=scale)
        assert np.array_equal(a.gain, make_controller("lqr", full, weight_scale=same).gain)
    for loop_gain in (0.0, -1.0, math.nan):  # positive feedback of the force, or NaN commands
        with pytest.raises(ValueError, match="force_loop_gain .* must be finite and > 0"):
            PIDController.from_env(env_for(actuator="hydraulic"), force_loop_gain=loop_gain)


def test_each_cylinder_of_both_may_have_its_own_force_loop_gain():
    """On `both` the hydraulic force loop's gain is one number or one per cylinder: with
    no outer gains each cylinder's spool command is minus its gain times its measured
    force over its force limit (the inner loop's law, computed here from the
    observation)."""
    env = env_for(placement="both", actuator="hydraulic")
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        obs, *_ = env.step(np.array([0.5, -0.5], np.float32))
    zero = {"kp": 0.0, "ki": 0.0, "kd": 0.0}
    pid = PIDController.from_env(
        env,
        gains={"secondary": zero, "primary": zero},
        force_loop_gain={"secondary": 2.0, "primary": 0.05},
    )
    layout = env.unwrapped.sim.observation_layout
    force = [
        obs[layout.names.index(f"{loop}_force")]
        * layout.scales[layout.names.index(f"{loop}_force")]
        for loop in ("secondary", "primary")
    ]
    limits = env.unwrapped.config.limits.force_max("both")
    expected = [-2.0 * force[0] / limits[0], -0.05 * force[1] / limits[1]]
    np.testing.assert_allclose(pid.predict(obs)[0], np.clip(expected, -1, 1), rtol=1e-6)
    assert pid.gains_dict()["force_loop_gain"] == {"secondary": 2.0, "primary": 0.05}
    shared = PIDController.from_env(
        env, gains={"secondary": zero, "primary": zero}, force_loop_gain=0.5
    )
    assert shared.gains_dict()["force_loop_gain"] == 0.5
    for bad, message in (
        ({"secondary": 2.0}, r"one per loop \['secondary', 'primary'\]; got the loops"),
        ({"secondary": 2.0, "primary": 0.0}, "must be finite and > 0"),
        ({"secondary": 2.0, "primary": True}, "must be finite and > 0"),
        (True, "must be finite and > 0"),
    ):
        with pytest.raises(ValueError, match=message):
            PIDController.from_env(
                env, gains={"secondary": zero, "primary": zero}, force_loop_gain=bad
            )


def test_a_controller_refuses_an_env_it_was_not_built_for():
    """A PID tuned for the secondary placement has the primary's observation width, so
    predict() alone cannot tell: run_episodes and evaluate ask the controller first."""
    pid = make_controller("pid", env_for())
    seeds = eval_seeds(2)
    for kwargs, key in (
        ({"placement": "primary"}, "placement='secondary', the env has placement='primary'"),
        ({"actuator": "lag"}, "actuator='ideal', the env has actuator='lag'"),
        ({"dt": 0.005}, "dt=0.01, the env has dt=0.005"),
        ({"preview_seconds": 0.1}, "preview_seconds=0.0, the env has preview_seconds=0.1"),
        ({"weighting": "Wb"}, "weighting='Wk', the env has weighting='Wb'"),  # observed states
        (  # an action is a fraction of this force
            {"limits": {"secondary_force_max": 6000.0}},
            "limits.secondary_force_max=12000.0, the env has limits.secondary_force_max=6000.0",
        ),
    ):
        with pytest.raises(ValueError, match=re.escape(key) + ".*make_controller\\('pid', env\\)"):
            run_episodes(pid, {"track": "random", **kwargs}, seeds)
    with pytest.raises(ValueError, match=r"observation='full', the env has observation='sensors'"):
        run_episodes(make_controller("lqr", env_for(observation="full")), {}, seeds)
    with pytest.raises(ValueError, match="policy 'pid' runs on placement='primary'.*'secondary'"):
        evaluate({"pid": (pid, {"placement": "primary"})}, "secondary", episodes=1, progress=False)
    with pytest.raises(ValueError, match="built for placement='secondary'"):
        evaluate({"pid": (pid, {"placement": "primary"})}, "primary", episodes=1, progress=False)
    with pytest.raises(ValueError, match="no policies"):
        evaluate({}, "secondary", episodes=1, progress=False)
    for entry, message in (  # unpacking errors and an AttributeError, before
        (pid, r"policies\['pid'\] must be a pair \(policy, env_kwargs"),
        ((pid,), r"must be a pair"),
        ((pid, "secondary"), r"must be a pair"),
        ((object(), {}), r"object has no predict\(obs, ...\)"),
    ):
        with pytest.raises(ValueError, match=message):
            evaluate({"pid": entry}, "secondary", episodes=1, progress=False)
    for episodes in (0, 1001, 2.0):
        with pytest.raises(ValueError, match=r"episodes must be an integer in \[1, 1000\]"):
            evaluate({"pid": (pid, {})}, "secondary", episodes=episodes, progress=False)
    with pytest.raises(ValueError, match="seeds is empty"):
        run_episodes(pid, {}, [])
    with pytest.raises(ValueError, match="seeds must be a list of track seeds"):
        run_episodes(pid, {}, 3)  # a TypeError of len(), before

    class Bare:  # predict() returning the actions alone, not SB3's (actions, state)
        def predict(self, obs, **_):
            return np.zeros((len(obs), 1))

    with pytest.raises(TypeError, match=r"Bare.predict must return \(actions, state\)"):
        run_episodes(Bare(), {"episode_seconds": 0.1}, [0])
    # What a robustness test changes is allowed: the track, drawn bogies, sensor noise.
    kw = {"track": "random", "randomize_params": True, "sensor_noise": 0.05}
    noisy = run_episodes(pid, kw, seeds).weighted_rms_accel()
    clean = run_episodes(pid, {"track": "random"}, seeds).weighted_rms_accel()
    assert np.all(np.isfinite(noisy)) and not np.allclose(noisy, clean)


def test_an_sb3_model_of_the_users_own_is_evaluated_on_its_env_and_refused_on_another(
    tmp_path,
):
    """A model trained outside train.py has SB3's predict() and its spaces but no
    check_env: its spaces are checked against the env's, so another placement,
    observation or preview is refused naming the env, not by SB3 deep in predict."""
    from stable_baselines3 import PPO

    from agents import PPOAgent

    kw = {"placement": "secondary", "track": "random", "episode_seconds": 1.0}
    model = PPO("MlpPolicy", gym.make("QuarterBogie-v0", **kw), seed=0, device="cpu")
    result = evaluate({"mine": (model, kw)}, "secondary", episodes=1, progress=False)
    assert np.all(np.isfinite(result.metrics["mine"]["random"]["weighted_rms_accel"]))
    for change, shapes in (
        ({"placement": "both"}, r"observation space has shape \(17,\), the env's \(18,\)"),
        ({"observation": "full"}, r"shape \(17,\), the env's \(15,\)"),
        ({"preview_seconds": 0.1}, r"shape \(17,\), the env's \(27,\).*preview_seconds=0.1"),
    ):
        other = {**kw, **change}
        placement = other["placement"]
        with pytest.raises(ValueError, match=shapes + ".*the env arguments the policy was"):
            evaluate({"mine": (model, other)}, placement, episodes=1, progress=False)
        with pytest.raises(ValueError, match=shapes):
            run_episodes(model, other, [0])
    # Same observation size, another action size: a secondary policy on a primary env
    # would run; one made for both on secondary's 17 entries is refused by its actions.
    both = PPO("MlpPolicy", gym.make("QuarterBogie-v0", placement="both"), device="cpu")
    both.observation_space = model.observation_space
    with pytest.raises(ValueError, match=r"action space has shape \(2,\), the env's \(1,\)"):
        run_episodes(both, kw, [0])
    # Such a model has no run folder: PPOAgent.load says how to evaluate it instead.
    model.save(tmp_path / "mine.zip")
    told = r"not in a run folder.*PPO.load.*PPOAgent.from_model.*agents.evaluation"
    with pytest.raises(ValueError, match=told):
        PPOAgent.load(tmp_path / "mine.zip")


def tune(*args, check=True, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "agents.tune", *args],
        capture_output=True,
        text=True,
        check=check,
        timeout=300,
        cwd=cwd,
    )


def test_two_tuning_workers_share_one_study(tmp_path):
    storage = f"sqlite:///{tmp_path}/study.db"
    common = [
        "--controller",
        "skyhook",
        "--placement",
        "secondary",
        "--trials",
        "6",
        "--episodes",
        "2",
        "--seconds",
        "0.5",
        "--storage",
        storage,
        "--study",
        "shared",
    ]
    workers = [
        subprocess.Popen(
            [sys.executable, "-m", "agents.tune", *common],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for _ in range(2)
    ]
    for w in workers:
        _, err = w.communicate(timeout=300)
        assert w.returncode == 0, err.decode()
    from agents.tune import SAMPLERS

    for sampler in SAMPLERS:  # one study per sampler, each filled once by the two workers
        study = optuna.load_study(study_name=f"shared-{sampler}", storage=storage)
        complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        assert len([t for t in complete if "polish" not in t.user_attrs]) == 6


def fake_returns(monkeypatch, episode_return):
    """agents.tune's trials scored ``episode_return()`` without an episode run, and its
    TPE study alone: for tests of how a study is shared, stopped and continued."""
    from types import SimpleNamespace

    def episodes(controller, env_kw, seeds, dense):
        return SimpleNamespace(returns=np.array([episode_return()]))

    monkeypatch.setattr(agents.tune, "run_episodes", episodes)
    monkeypatch.setattr(agents.tune, "SAMPLERS", ("tpe",))


def test_a_trial_another_worker_finished_first_does_not_end_the_tuning(tmp_path, monkeypatch):
    """Two workers starting together can both take the one queued trial (SQLite locks
    no rows); the second to finish cannot record it. Optuna's UpdateFinishedTrialError
    ended that worker (seen in test_two_tuning_workers_share_one_study now and then);
    now it goes on, and the study gets its trials."""
    storage = f"sqlite:///{tmp_path}/study.db"
    finished_elsewhere = []

    def episode_return():
        (summary,) = [s for s in optuna.get_all_study_summaries(storage) if len(s.study_name)]
        other = optuna.load_study(study_name=summary.study_name, storage=storage)  # the other
        (running,) = other.get_trials(states=(optuna.trial.TrialState.RUNNING,))
        if not finished_elsewhere:  # the first trial: the other worker finishes it first
            other.tell(running.number, -1.0)
            finished_elsewhere.append(running.number)
        return -2.0 - running.number

    fake_returns(monkeypatch, episode_return)
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "3"]
    agents.tune.main([*argv, "--polish", "0", "--no-progress", "--storage", storage])
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    assert finished_elsewhere == [0]
    assert [(t.number, t.state.name, t.value) for t in study.trials] == [
        (0, "COMPLETE", -1.0),  # the other worker's result, kept
        (1, "COMPLETE", -3.0),
        (2, "COMPLETE", -4.0),
    ]


def test_a_tuning_says_a_speed_likely_in_km_h_once(tmp_path, capsys):
    """--speed 75 (270 km/h) reaches the env of every trial and of the polish: one
    ``python -m agents.tune: warning:`` line says it, not Python's lines naming
    dataclasses.py."""
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "3"]
    argv += ["--episodes", "1", "--seconds", "1", "--speed", "75", "--polish", "1"]
    res = call_main(
        capsys, agents.tune.main, *argv, "--no-progress", "--storage", f"sqlite:///{tmp_path}/t.db"
    )
    assert res.returncode == 0, res.stderr
    said = "speed 75 m/s is 270 km/h, above any ICF coach's 160 km/h"
    assert res.stderr.count(said) == 1 and f"python -m agents.tune: warning: {said}" in res.stderr
    assert "dataclasses.py" not in res.stderr and "UserWarning" not in res.stderr


def test_a_tuning_interrupted_and_run_again_reaches_its_trials(tmp_path, monkeypatch):
    """The same command goes on from an interrupted study. A trial failed by the Ctrl-C
    took a trial number, and the search stopped at trial number --trials, so the study
    ended a trial short for each one failed; it now stops at --trials complete."""
    storage = f"sqlite:///{tmp_path}/study.db"
    calls = []

    def episode_return():
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C in the third trial
        return -float(len(calls))

    fake_returns(monkeypatch, episode_return)
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "5"]
    argv += ["--polish", "0", "--no-progress", "--storage", storage]
    with pytest.raises(SystemExit) as stop:
        agents.tune.main(argv)
    assert stop.value.code == 130
    agents.tune.main(argv)  # the same command again
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    states = [t.state.name for t in study.trials]
    assert states.count("FAIL") == 1 and states.count("COMPLETE") == 5


def test_a_tuning_killed_outright_fails_its_trial_and_tries_it_again_when_run_again(
    tmp_path, monkeypatch, capsys
):
    """A search killed in a trial (kill -9, the out-of-memory killer) left it RUNNING
    for good: the same command then ended with a trial fewer than --trials complete,
    and the killed trial's gains were never tried. Its process is gone: failed, retried."""
    storage = f"sqlite:///{tmp_path}/study.db"
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "5"]
    argv += ["--polish", "0", "--no-progress", "--storage", storage]
    code = (
        "import os, types, numpy as np, agents.tune\n"
        "calls = []\n"
        "def episodes(controller, env_kw, seeds, dense):\n"
        "    calls.append(1)\n"
        "    if len(calls) == 3:\n"
        "        os._exit(9)  # as kill -9 in the third trial\n"
        "    return types.SimpleNamespace(returns=np.array([-float(len(calls))]))\n"
        "agents.tune.run_episodes = episodes\n"
        "agents.tune.SAMPLERS = ('tpe',)\n"
        f"agents.tune.main({argv!r})\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 9, res.stderr
    (summary,) = optuna.get_all_study_summaries(storage)
    killed = optuna.load_study(study_name=summary.study_name, storage=storage).trials[2]
    assert killed.state == optuna.trial.TrialState.RUNNING

    fake_returns(monkeypatch, lambda: -1.0)
    agents.tune.main(argv)  # the same command again
    trials = optuna.load_study(study_name=summary.study_name, storage=storage).trials
    states = [t.state.name for t in trials]
    assert states[2] == "FAIL" and states.count("COMPLETE") == 5, states
    (retry,) = [t for t in trials if t.system_attrs.get("failed_trial") == 2]
    assert retry.params == killed.params and retry.state.name == "COMPLETE"
    assert "trial 2 of study" in capsys.readouterr().err


def test_only_trials_whose_process_is_gone_from_this_machine_are_failed(tmp_path):
    """Trials run by a live process, on another machine or in another container, copied
    into a retry, or never marked stay RUNNING; a trial whose process here has ended is
    failed and queued again."""
    study = optuna.create_study(storage=f"sqlite:///{tmp_path}/s.db", direction="maximize")
    here = agents.tune.this_machine()
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)  # fmt: skip
    dead = int(ended.stdout)
    with subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]) as alive:
        workers = [
            f"{here}/{alive.pid}#0",  # alive
            f"another-host/{here.split('/', 1)[1]}/{dead}#1",  # another machine's
            f"{here}/{dead}#0",  # a retry's copy of trial 0's: not trial 2's process
            None,  # asked, not yet marked
            f"{here.rsplit('/', 1)[0]}/pid:[1]/{dead}#4",  # a container's, on this host
            f"{here}/{dead}#5",  # gone
        ]
        for worker in workers:
            trial = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
            if worker is not None:
                trial.set_user_attr(agents.tune.WORKER, worker)
        assert agents.tune.fail_dead_trials(study, "test") == [5]
        assert agents.tune.fail_dead_trials(study, "test") == []  # told once, queued once
        alive.kill()
    assert [t.state.name for t in study.trials] == ["RUNNING"] * 5 + ["FAIL", "WAITING"]
    assert study.trials[6].params == study.trials[5].params


def test_a_tuning_given_more_trials_searches_on_after_its_polish(tmp_path, monkeypatch, capsys):
    """The same study with a larger --trials goes on searching. The polish's
    evaluations, added to the study as trials, counted as search trials, so that
    study stopped at once."""
    storage = f"sqlite:///{tmp_path}/study.db"
    calls = []

    def episode_return():
        calls.append(1)
        return -1.0 - 0.01 * len(calls)

    fake_returns(monkeypatch, episode_return)
    argv = ["--controller", "skyhook", "--placement", "secondary", "--no-progress"]
    argv += ["--storage", storage, "--study", "s"]
    agents.tune.main([*argv, "--trials", "3", "--polish", "4"])
    assert "none run" not in capsys.readouterr().err
    agents.tune.main([*argv, "--trials", "5", "--polish", "0"])
    assert "none run" not in capsys.readouterr().err
    trials = optuna.load_study(study_name="s-tpe", storage=storage).trials
    search = [t for t in trials if "polish" not in t.user_attrs]
    assert [t.state.name for t in search] == ["COMPLETE"] * 5
    assert sum("polish" in t.user_attrs for t in trials) == 4
    # The same --trials again: each sampler's study is full, and the tuner says so
    agents.tune.main([*argv, "--trials", "5", "--polish", "0"])
    err = capsys.readouterr().err
    for name in agents.tune.SAMPLERS:
        assert (
            f"python -m agents.tune: note: study 's-{name}' has 5 trials of the 5 asked "
            "(--trials) already: none run"
        ) in err
    after = optuna.load_study(study_name="s-tpe", storage=storage).trials
    assert len(after) == len(trials)  # no trial added, not even one found the study full


def test_two_workers_starting_the_last_trial_together_do_not_both_give_way(tmp_path, monkeypatch):
    """Two workers begin the study's last trial together, each seeing the other's
    running: the first begun runs it (with the first check of the count, each pruned
    itself, and the study ended a trial short; seen once in 3.10's run of
    test_two_tuning_workers_share_one_study)."""
    storage = f"sqlite:///{tmp_path}/study.db"
    ask = optuna.study.Study.ask
    others = []

    def ask_beside_another(self, *args, **kwargs):
        trial = ask(self, *args, **kwargs)
        if trial.number == 2:  # the last of 3: the other worker begins one just after
            other = optuna.load_study(study_name=self.study_name, storage=storage)
            others.append(ask(other).number)
        return trial

    monkeypatch.setattr(optuna.study.Study, "ask", ask_beside_another)
    fake_returns(monkeypatch, lambda: -1.0)
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "3"]
    agents.tune.main([*argv, "--polish", "0", "--no-progress", "--storage", storage])
    (summary,) = optuna.get_all_study_summaries(storage)
    trials = optuna.load_study(study_name=summary.study_name, storage=storage).trials
    assert others == [3]
    assert [t.state.name for t in trials] == ["COMPLETE"] * 3 + ["RUNNING"]


def test_tune_writes_gains_the_controller_loads(tmp_path):
    out = tune(
        "--controller",
        "pid",
        "--placement",
        "primary",
        "--trials",
        "2",
        "--episodes",
        "1",
        "--seconds",
        "0.3",
        "--storage",
        f"sqlite:///{tmp_path}/s.db",
        "--polish",
        "6",
        "--write-gains",
        "--gains-dir",
        str(tmp_path),
    )
    assert "wrote" in out.stdout
    import json

    record = json.loads((tmp_path / "pid-primary-ideal.json").read_text())
    assert record["command"].startswith("python -m agents.tune --controller pid")
    # the best of the samplers' studies is polished and kept
    assert record["studies"][record["sampler"]] == max(record["studies"].values())
    assert record["polish"]["from"] == max(record["studies"].values())
    assert record["objective"]["mean_return"] == record["polish"]["to"] >= record["polish"]["from"]
    assert record["trials"] == {"tpe": 2, "mvtpe": 2}  # the polish's evaluations aside
    pid = PIDController.from_env(env_for(placement="primary"), gains=record["gains"])
    # on the ideal actuator the search includes the PID's output low-pass
    from agents.tune import OUTPUT_FILTER_RANGE

    low, high = OUTPUT_FILTER_RANGE
    assert low <= record["gains"]["output_filter"] <= high
    assert pid.output_filter == record["gains"]["output_filter"]


def test_a_search_never_ends_worse_than_the_shipped_gains(tmp_path):
    """Each study starts from the gains already there: two random trials alone end far
    below the shipped gains (-212 to -771 against their -184 in five runs of the code
    before; for a 24 kN actuator TPE's 400 trials ended at -199.3 against their -129.4).
    The reference is the shipped gains' return on the tuning env and seeds, computed
    here."""
    import json

    from agents.base import load_gains
    from agents.tune import TUNING_SEED_OFFSET, env_kwargs, train_seeds

    argv = ["--controller", "pid", "--placement", "secondary", "--trials", "2"]
    argv += ["--episodes", "2", "--seconds", "10", "--polish", "0"]
    argv += ["--storage", f"sqlite:///{tmp_path}/s.db", "--write-gains", "--gains-dir"]
    out = tune(*argv, str(tmp_path))
    record = json.loads((tmp_path / "pid-secondary-ideal.json").read_text())
    env_kw = env_kwargs("pid", "secondary", "ideal", 10.0)
    shipped = load_gains("pid", "secondary", "ideal")
    pid = PIDController.from_env(env_for(**env_kw), gains=shipped["gains"])
    reference = float(
        np.mean(run_episodes(pid, env_kw, train_seeds(2, TUNING_SEED_OFFSET)).returns)
    )
    assert record["started_from"][0]["mean_return"] == pytest.approx(reference, rel=1e-12)
    # named by its place in the package, not by this machine's path to it
    assert record["started_from"][0]["gains"] == "agents/gains/pid-secondary-ideal.json"
    assert record["objective"]["mean_return"] >= reference
    unbeaten = record["objective"]["mean_return"] == record["started_from"][0]["mean_return"]
    assert ("no trial beat the gains it started from" in out.stderr) == unbeaten


def test_a_study_of_older_code_is_not_polished_and_says_so(tmp_path, capsys):
    """A study kept from before the PID's output filter has trials without it: the
    polish would need a parameter the trial lacks, so it is skipped with a note."""
    import agents.tune

    storage = f"sqlite:///{tmp_path}/s.db"
    log = optuna.distributions.FloatDistribution(1e-3, 1e7, log=True)
    old = {"secondary_kp": 2e4, "secondary_ki": 2e5, "secondary_kd": 1.0}
    for sampler in agents.tune.SAMPLERS:
        study = optuna.create_study(
            storage=storage, study_name=f"old-{sampler}", direction="maximize"
        )
        study.add_trial(
            optuna.trial.create_trial(params=old, distributions=dict.fromkeys(old, log), value=-1.0)
        )
    argv = ["--controller", "pid", "--placement", "secondary", "--trials", "1"]
    argv += ["--episodes", "1", "--seconds", "0.3", "--storage", storage, "--study", "old"]
    result = agents.tune.main([*argv, "--no-progress"])
    assert "a study of older code): not polished" in capsys.readouterr().err
    assert result["objective"]["mean_return"] == -1.0
    assert result["gains"] == {"secondary": {"kp": 2e4, "ki": 2e5, "kd": 1.0}}


def test_polish_finds_a_known_optimum_within_the_ranges():
    """Nelder-Mead in the logarithm of the gains from a trial a decade or more away: an
    objective with its peak at a = 3, b = 0.05 inside the ranges, and one whose peak lies
    beyond b's upper bound, 0.1 (whose exp(log()) is 0.10000000000000002), where the
    polish must stop at the bound."""
    from agents.tune import polish

    space = {
        "a": optuna.distributions.FloatDistribution(0.01, 100.0, log=True),
        "b": optuna.distributions.FloatDistribution(0.001, 0.1, log=True),
    }
    for peak_b, expected_b in ((0.05, 0.05), (20.0, 0.1)):
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = optuna.create_study(direction="maximize")

        def value(p, peak_b=peak_b):
            return -(math.log(p["a"] / 3.0) ** 2) - math.log(p["b"] / peak_b) ** 2

        start = {"a": 0.2, "b": 0.005}
        study.add_trial(
            optuna.trial.create_trial(params=start, distributions=space, value=value(start))
        )
        before, after = polish(study, value, space, evaluations=300)
        assert before == value(start) and after == study.best_value > before
        best = study.best_trial.params
        assert best["a"] == pytest.approx(3.0, rel=0.01)
        assert best["b"] == pytest.approx(expected_b, rel=0.01)
        assert all(
            space[k].low <= v <= space[k].high for t in study.trials for k, v in t.params.items()
        )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"gains": ', "does not start from these gains: .*: not readable tuned gains"),
        ('{"gains": {"secondary": {"kp": 1.0}}}', "are not skyhook gains of placement"),
        ('{"gains": {"primary": 4e4}}', "not skyhook gains .*no entry 'secondary'"),
        ('{"gains": {"secondary": 1e9}}', r"outside its ranges \(secondary_c_sky in \[1000, "),
        ('{"gains": {"secondary": 4e4, "force_loop_gain": 2}}', "they set .*force_loop_gain"),
    ],
)
def test_gains_a_search_cannot_start_from_are_said_not_passed_over(tmp_path, text, message):
    """A --gains-dir's file the search could not start from was passed over silently,
    and --write-gains then replaced it; the shipped gains are still a start."""
    from agents.tune import GAINS_DIR, starting_points

    (tmp_path / "skyhook-secondary-ideal.json").write_text(text)
    with pytest.warns(UserWarning, match=message):
        starts = starting_points("skyhook", "secondary", "ideal", [GAINS_DIR, tmp_path])
    assert [path for path, _ in starts] == [GAINS_DIR / "skyhook-secondary-ideal.json"]


@pytest.mark.parametrize("controller", ["pid", "skyhook", "lqr"])
@pytest.mark.parametrize("placement", ["secondary", "primary", "both"])
@pytest.mark.parametrize("actuator", ["ideal", "lag", "hydraulic"])
def test_every_shipped_gain_is_a_starting_point_of_its_search(controller, placement, actuator):
    """A search starts from the shipped gains only if they are a point of its space (the
    same parameters, within the ranges): ranges narrowed later would drop them silently.
    And the parameters map back to the very gains."""
    from agents.base import load_gains
    from agents.tune import GAINS_DIR, kwargs_from_params, starting_points

    shipped = load_gains(controller, placement, actuator)
    if shipped is None:
        pytest.skip("none shipped")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # none is said to be no start
        [(path, params)] = starting_points(controller, placement, actuator, [GAINS_DIR])
    assert path == GAINS_DIR / f"{controller}-{placement}-{actuator}.json"
    kw = kwargs_from_params(controller, placement, params)
    assert kw.get("gains", kw) == shipped["gains"]


def test_tuning_both_hydraulic_gives_each_cylinder_its_force_loop_gain(tmp_path):
    """The two cylinders of `both` differ (the tuned gains: 0.09 and 2.1), so each has
    its own loop gain, searched over FORCE_LOOP_RANGE; the gains file loads."""
    import json

    from agents.tune import FORCE_LOOP_RANGE

    tune(
        *("--controller", "pid", "--placement", "both", "--actuator", "hydraulic"),
        *("--trials", "2", "--episodes", "1", "--seconds", "0.3"),
        *("--storage", f"sqlite:///{tmp_path}/s.db", "--write-gains", "--gains-dir", str(tmp_path)),
    )
    gains = json.loads((tmp_path / "pid-both-hydraulic.json").read_text())["gains"]
    loop_gains = gains["force_loop_gain"]
    assert sorted(loop_gains) == ["primary", "secondary"]
    assert all(FORCE_LOOP_RANGE[0] <= k <= FORCE_LOOP_RANGE[1] for k in loop_gains.values())
    pid = PIDController.from_env(env_for(placement="both", actuator="hydraulic"), gains=gains)
    assert pid.force_loop_gain.tolist() == [loop_gains["secondary"], loop_gains["primary"]]
    assert "output_filter" not in gains  # the servo is a low-pass itself


def test_ctrl_c_while_tuning_keeps_the_study_and_says_so(tmp_path, monkeypatch, capsys):
    import agents.tune

    calls = []

    def interrupted_on_the_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return run_episodes(*args, **kwargs)

    monkeypatch.setattr(agents.tune, "run_episodes", interrupted_on_the_third)
    storage = f"sqlite:///{tmp_path}/s.db"
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "5"]
    argv += ["--episodes", "1", "--seconds", "0.3", "--storage", storage]
    with pytest.raises(SystemExit) as stop:
        agents.tune.main(argv)
    assert stop.value.code == 130
    assert f"interrupted; the finished trials are kept in {storage}" in capsys.readouterr().err
    study = optuna.load_study(study_name=optuna.get_all_study_names(storage)[0], storage=storage)
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE", "FAIL"]


def test_baselines_are_tuned_on_the_env_ppo_trains_on(tmp_path):
    from agents.ppo import load_hyperparams
    from agents.tune import env_kwargs

    ppo_env = load_hyperparams("secondary", "ideal")["env"]
    env = env_kwargs("pid", "secondary", "ideal", 10.0)
    assert env["track"] == ppo_env["track"] and env["observation"] == "sensors"
    assert env_kwargs("lqr", "secondary", "ideal", 10.0)["observation"] == "full"
    assert env_kwargs("pid", "secondary", "ideal", 10.0, track="step")["track"] == "step"
    config = tmp_path / "hp.yml"
    config.write_text("default:\n  env: {track: bump, reward_weights: {effort: 0.002}}\n")
    env = env_kwargs("skyhook", "both", "lag", 5.0, config=config)
    assert env["track"] == "bump" and env["reward_weights"] == {"effort": 0.002}
    assert (env["placement"], env["actuator"], env["episode_seconds"]) == ("both", "lag", 5.0)


def test_every_shipped_gain_was_tuned_on_its_case_s_training_env():
    """The shipped gains fit the bogie, cost, control period and limits PPO trains on
    (ppo.yml's env of the case, the nominal bogie), so a default comparison warns of
    nothing."""
    from agents.base import TUNABLE, load_gains, tuning_differences
    from agents.tune import env_kwargs

    for name in TUNABLE:
        for placement in ("secondary", "primary", "both"):
            for actuator in ("ideal", "lag", "hydraulic"):
                record = load_gains(name, placement, actuator)
                assert record is not None, (name, placement, actuator)
                env = EnvConfig.from_kwargs(**env_kwargs(name, placement, actuator, 10.0))
                assert tuning_differences(record["env"], env) == [], record["path"]


@pytest.mark.parametrize(
    "change, named",
    [  # the nominal values: the paper's coach mass, the reward's weight, the 10-ms step
        ({"params": {"coach_mass": 12000.0}}, "params.coach_mass 12000 here, 8000 tuned"),
        ({"reward_weights": {"effort": 0.002}}, "reward_weights.effort 0.002 here, 0.02 tuned"),
        ({"dt": 0.005}, "dt 0.005 here, 0.01 tuned"),
        ({"weighting": "Wb"}, "weighting 'Wb' here, 'Wk' tuned"),
        (
            {"limits": {"secondary_force_max": 6000.0}},
            "limits.secondary_force_max 6000 here, 12000 tuned",
        ),
    ],
)
def test_gains_tuned_for_another_bogie_or_cost_say_so(change, named):
    for name in ("pid", "skyhook", "lqr"):
        env = env_for(**SECONDARY, observation=observation_for(name), **change)
        with pytest.warns(UserWarning, match="tuned for another env") as caught:
            make_controller(name, env)
        message = str(caught[0].message)
        assert named in message and f"{name}-secondary-ideal.json" in message
        command = f"agents.tune --controller {name} --placement secondary --actuator ideal"
        # agents.tune has a flag for the weighting; the rest of the env takes a file
        flags = " --weighting Wb" if "weighting" in change else " --config FILE"
        assert command + flags + " --write-gains --gains-dir DIR" in message
        assert ("FILE: the env as" in message) == ("weighting" not in change)


def test_the_command_for_gains_of_the_env_s_weighting_tunes_gains_that_fit(tmp_path):
    """The warning's command, run as printed (with a tiny budget), writes gains that
    fit the Wb env: they warn no more. With the bogie changed too, it takes a file."""
    import shlex

    from agents.base import gains_from

    env = env_for(**SECONDARY, weighting="Wb")
    with pytest.warns(UserWarning, match="tuned for another env") as caught:
        make_controller("skyhook", env)
    message = str(caught[0].message)
    command = message.split("tune them on this env: ")[1].split(", then")[0]
    words = shlex.split(command.replace("DIR", str(tmp_path)))
    assert words[:3] == ["python", "-m", "agents.tune"] and "--config" not in words
    # in a folder of its own: the study's default storage is runs/tune/ where it runs
    args = (*words[3:], "--trials", "2", "--polish", "0", "--episodes", "1", "--no-progress")
    tune(*args, cwd=tmp_path)
    assert list((tmp_path / "runs" / "tune").glob("*.db"))  # there, not in the checkout
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        given, elsewhere, path = gains_from(tmp_path, "skyhook", env.unwrapped.config)
    assert elsewhere == [] and path == tmp_path / "skyhook-secondary-ideal.json" and given
    both = env_for(**SECONDARY, weighting="Wb", params={"coach_mass": 12000.0})
    with pytest.warns(UserWarning, match="--weighting Wb --config FILE --write-gains"):
        make_controller("skyhook", both)


def test_gains_of_a_folder_are_checked_as_the_shipped_ones(tmp_path):
    import json

    from agents.base import gains_from

    config = EnvConfig.from_kwargs(**SECONDARY)
    none = ({}, [], None)
    assert gains_from(None, "pid", config) == none and gains_from(tmp_path, "pid", config) == none
    assert gains_from(tmp_path, "lqg", config) == none  # designed, not tuned
    pid = {"secondary": {"kp": 1.0, "ki": 2.0, "kd": 3.0}}
    (tmp_path / "pid-secondary-ideal.json").write_text(json.dumps({"gains": pid}))
    with pytest.warns(UserWarning, match="records no env they were tuned on"):
        given, elsewhere, path = gains_from(tmp_path, "pid", config)
    assert given == {"gains": pid} and elsewhere == [
        "the file records no env they were tuned on ('env', as tune writes)"
    ]
    assert path == tmp_path / "pid-secondary-ideal.json"
    (tmp_path / "lqr-secondary-ideal.json").write_text(json.dumps({"gains": {}, "env": {}}))
    with pytest.raises(ValueError, match="lqr-secondary-ideal.json: LQR's tuned gains are a"):
        gains_from(tmp_path, "lqr", config)


@pytest.mark.parametrize(
    ("name", "gains", "message"),
    [
        # before: a TypeError traceback (skyhook's null, list or mapping), true run as a
        # gain of 1 (skyhook's, a PID's ki) and text as its number (a PID's "1", skyhook's
        # "4e4"), or messages that named no gain
        ("skyhook", {"secondary": None}, "skyhook gain of loop 'secondary' must be a finite"),
        ("skyhook", {"secondary": True}, "skyhook gain of loop 'secondary' must be a finite"),
        ("skyhook", {"secondary": {"kp": 1.0}}, "skyhook gain of loop 'secondary' must be"),
        ("skyhook", [True], "skyhook gains must be finite numbers >= 0 N s/m, got \\[True\\]"),
        ("skyhook", ["4e4"], "skyhook gains must be finite numbers"),
        ("pid", {"secondary": None}, "PID loop 'secondary' needs the gains .* as a mapping"),
        ("pid", {"secondary": [1.0, 2.0, 3.0]}, "PID loop 'secondary' needs the gains"),
        ("pid", {"secondary": {"kp": 1.0, "ki": 2.0}}, "missing \\['kd'\\]"),
        ("pid", {"secondary": {"kp": 1.0, "ki": True, "kd": 0.0}}, "PID gain ki of loop"),
        ("pid", {"secondary": {"kp": "1", "ki": 2.0, "kd": 0.0}}, "PID gain kp of loop"),
        ("pid", [[1.0, 2.0, None]], "PID gains must be numbers"),
        ("pid", [[1.0, 2.0], [3.0]], "PID gains must be numbers"),
    ],
)
def test_gains_that_are_not_numbers_are_refused_by_name(name, gains, message):
    with pytest.raises(ValueError, match=message):
        make_controller(name, env_for(), gains=gains)


def test_numpy_numbers_are_gains():
    sky = make_controller("skyhook", env_for(), gains={"secondary": np.float32(4e4)})
    pid = make_controller("pid", env_for(), gains=np.array([[1, 2, 0]], dtype=np.int64))
    assert sky.gains.tolist() == [4e4] and pid.gains.tolist() == [[1.0, 2.0, 0.0]]


@pytest.mark.parametrize(
    ("name", "gains", "message"),
    [  # null had run the shipped gains, and LQR's null its default weights, under the
        # file's name; true had run as a skyhook gain of 1 N s/m
        ("pid", None, "tuned gains need a 'gains' entry \\(as tune writes\\), got null"),
        ("skyhook", True, "skyhook gains must be finite numbers >= 0 N s/m, got True"),
        ("lqr", {"weight_scale": None}, "LQR's tuned gains are a 'weight_scale' \\(a number"),
        ("lqr", [1.0], "LQR's tuned gains are a 'weight_scale' \\(a number"),
    ],
)
def test_a_gains_file_without_gains_is_refused_not_left_to_the_defaults(
    tmp_path, name, gains, message
):
    from agents.base import gains_from, make_tuned_controller

    path = tmp_path / f"{name}-secondary-ideal.json"
    path.write_text(json.dumps({"gains": gains, "env": {}}))
    observation = "full" if name == "lqr" else "sensors"
    env = env_for(observation=observation)
    with pytest.raises(ValueError, match=f"{re.escape(str(path))}: {message}"):
        make_tuned_controller(name, env, gains_from(tmp_path, name, env.unwrapped.config))


def test_a_gains_file_s_gains_may_be_the_controller_s_array(tmp_path):
    """As the controllers take them: a hand-written file's [[kp, ki, kd]] for the PID."""
    from agents.base import gains_from, make_tuned_controller

    path = tmp_path / "pid-secondary-ideal.json"
    path.write_text(json.dumps({"gains": [[1.0, 2.0, 0.5]]}))
    env = env_for()
    with pytest.warns(UserWarning, match="records no env they were tuned on"):
        given = gains_from(tmp_path, "pid", env.unwrapped.config)
    assert make_tuned_controller("pid", env, given).gains.tolist() == [[1.0, 2.0, 0.5]]


def test_a_tuned_controller_s_refusal_names_its_gains_file(tmp_path):
    from agents.base import gains_from, make_tuned_controller

    path = tmp_path / "skyhook-secondary-ideal.json"
    path.write_text(json.dumps({"gains": {"secondary": -1.0}, "env": {}}))
    env = env_for()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tuned for another env: the empty record
        given = gains_from(tmp_path, "skyhook", env.unwrapped.config)
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: skyhook gains must be"):
        make_tuned_controller("skyhook", env, given)
    with pytest.raises(ValueError, match="^skyhook gains must be"):  # no file: no name
        make_tuned_controller("skyhook", env, given._replace(path=None))


def test_gains_a_tuner_without_a_start_wrote_say_so(tmp_path):
    """A gains file python -m agents.tune wrote before its searches started from the
    gains already there (no 'started_from') may sit far from the optimum: its use warns,
    naming the command that tunes it again; one the tuner writes now does not, nor a
    copy of the shipped file (25 of the 27 shipped files predate that start too)."""
    import json
    import warnings

    from agents.base import gains_from, load_gains

    config = EnvConfig.from_kwargs(**SECONDARY)
    record = load_gains("pid", "secondary", "ideal")
    record.pop("path")
    command = "python -m agents.tune --controller pid --placement secondary --write-gains"
    shipped = {k: v for k, v in record.items() if k != "started_from"} | {"command": command}
    loop = record["gains"]["secondary"]
    old = shipped | {"gains": {**record["gains"], "secondary": {**loop, "kp": 1.1 * loop["kp"]}}}
    path = tmp_path / "pid-secondary-ideal.json"
    path.write_text(json.dumps(old))
    with pytest.warns(UserWarning, match="tuned before python -m agents.tune started") as w:
        gains_from(tmp_path, "pid", config)
    assert f"tune again: {command}" in str(w[0].message)
    for quiet in (old | {"started_from": []}, shipped):
        path.write_text(json.dumps(quiet))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert gains_from(tmp_path, "pid", config).path == path
    # the shipped files without a start: copied, none warns
    for name in ("pid", "skyhook", "lqr"):
        for placement in ("secondary", "primary", "both"):
            for actuator in ("ideal", "lag", "hydraulic"):
                kept = load_gains(name, placement, actuator)
                if "started_from" in kept:
                    continue
                copy = tmp_path / Path(kept.pop("path")).name
                copy.write_text(json.dumps(kept))
                case = EnvConfig.from_kwargs(placement=placement, actuator=actuator, track="random")
                with warnings.catch_warnings():
                    warnings.simplefilter("error")
                    assert gains_from(tmp_path, name, case).path == copy


@pytest.mark.parametrize(
    "change",
    [
        {"track": "step"},
        {"speed": 40.0},
        {"episode_seconds": 5.0},
        {"sensor_noise": 0.05},
        {"randomize_params": True},
        {"preview_seconds": 0.1},
    ],
)
def test_gains_in_another_scenario_of_the_same_bogie_and_cost_do_not_warn(change):
    """What a tuned controller is tested in (tracks, noise, drawn bogies) may differ
    from what it was tuned in without a warning: that is the point of the test."""
    import warnings

    for name in ("pid", "skyhook", "lqr", "lqg"):
        kw = {**SECONDARY, "observation": observation_for(name), **change}
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            make_controller(name, env_for(**kw))


def test_tune_bad_inputs(tmp_path, capsys):
    bad = tune(  # a real process: a message, no traceback
        "--controller",
        "pid",
        "--placement",
        "secondary",
        "--storage",
        "nosuchdb://x/y",
        check=False,
    )
    assert (
        bad.returncode == 2
        and "python -m agents.tune: error: cannot open Optuna storage 'nosuchdb://x/y'"
        in bad.stderr
    )
    assert "Traceback" not in bad.stderr
    from agents.tune import main

    bad = call_main(capsys, main, "--controller", "pid", "--placement", "roof")
    assert bad.returncode == 2 and "invalid choice: 'roof'" in bad.stderr
    bad = call_main(capsys, main, "--controller", "fuzzy", "--placement", "secondary")
    assert bad.returncode == 2 and "invalid choice: 'fuzzy'" in bad.stderr
    args = ("--controller", "pid", "--placement", "secondary", "--episodes", "5000")
    bad = call_main(capsys, main, *args)  # one batch of 5000 a trial, each step recorded
    assert bad.returncode == 2 and "--episodes must be at most 1000, got 5000" in bad.stderr
    bad = call_main(capsys, main, "--controller", "pid", "--placement", "primary", "--polish", "-1")
    assert bad.returncode == 2 and "--polish must be >= 0, got -1" in bad.stderr
    config = tmp_path / "noisy.yml"  # an env the file gives, refused before any study
    config.write_text("default: {env: {sensor_noise: {coach_acc: 0.1}}}\n")
    utf16 = tmp_path / "utf16.yml"  # UTF-16 without its mark: codec's words, before
    utf16.write_text("default: {n_steps: 64}\n", encoding="utf-16-le")
    latin = tmp_path / "latin.yml"  # a Windows editor's "ANSI"
    latin.write_text("# Drehgestell für 12 t\ndefault: {n_steps: 64}\n", encoding="latin-1")
    for path, message in (
        (
            config,
            f"hyperparameter file {config}: its env: sensor_noise names unknown or unmeasured "
            "entries ['coach_acc']",
        ),
        (tmp_path / "none.yml", "cannot read hyperparameter file"),
        (
            utf16,
            f"hyperparameter file {utf16} is not UTF-8 text (it holds NUL bytes: UTF-16 "
            "without its byte-order mark?); save it as UTF-8 (or UTF-16 with its byte-order",
        ),
        (
            latin,
            f"hyperparameter file {latin} is not UTF-8 text (invalid start byte at byte 15, "
            "line 1)",
        ),
    ):
        args = ("--controller", "pid", "--placement", "secondary", "--config", str(path))
        bad = call_main(capsys, main, *args, "--storage", f"sqlite:///{tmp_path}/t.db")
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
    assert not (tmp_path / "t.db").exists()
    # Gains for another cost would replace the shipped ones, which default comparisons run.
    cheaper = tmp_path / "cheaper.yml"
    cheaper.write_text("default: {env: {reward_weights: {effort: 0.002}}}\n")
    args = ("--controller", "pid", "--placement", "secondary", "--config", str(cheaper))
    bad = call_main(capsys, main, *args, "--write-gains", "--storage", f"sqlite:///{tmp_path}/t.db")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert "(reward_weights.effort 0.002 here, 0.02 shipped)" in bad.stderr
    assert "--gains-dir DIR" in bad.stderr and not (tmp_path / "t.db").exists()
    # So would gains for drawn bogies or noisy sensors.
    for env, said in (
        ("{randomize_params: true}", "bogies drawn per episode here (randomize_params)"),
        ("{sensor_noise: 0.05}", "sensor noise 0.05 here, none shipped"),
    ):
        other = tmp_path / "other.yml"
        other.write_text(f"default: {{env: {env}}}\n")
        args = ("--controller", "pid", "--placement", "secondary", "--config", str(other))
        storage = f"sqlite:///{tmp_path}/t.db"
        bad = call_main(capsys, main, *args, "--write-gains", "--storage", storage)
        assert bad.returncode == 2 and said in bad.stderr and not (tmp_path / "t.db").exists()
    # A --gains-dir that cannot be written: refused before the search (a traceback after it,
    # before); one that does not exist, without --write-gains, is a typo
    in_a_file = tmp_path / "cheaper.yml" / "gains"
    args = ("--controller", "pid", "--placement", "secondary", "--storage", storage)
    small = ("--trials", "1", "--polish", "0", "--episodes", "1", "--seconds", "0.5")
    bad = call_main(capsys, main, *args, *small, "--write-gains", "--gains-dir", str(in_a_file))
    assert bad.returncode == 2 and not (tmp_path / "t.db").exists()
    assert f"--gains-dir {in_a_file}: cannot make a folder there (Not a directory)" in bad.stderr
    bad = call_main(capsys, main, *args, "--gains-dir", str(tmp_path / "no-such"))
    assert bad.returncode == 2 and "is not a folder (without --write-gains" in bad.stderr
    assert not (tmp_path / "no-such").exists()


def test_hydraulic_inner_force_loop_tracks_the_demand():
    from agents.base import Controller

    class ConstantForce(Controller):
        name = "constant"

        def _act(self, obs):
            return self.command_for(np.full((obs.shape[0], 1), 6e3), obs, loop_gain=3.0)

    kw = {"actuator": "hydraulic", "track": "step", "step_amplitude": 0.0, "episode_seconds": 2.0}
    ep = run_episodes(ConstantForce.from_env(env_for(**kw)), kw, [0])
    # the servo is an integrator (spool -> flow -> force rate): no steady-state error
    assert ep.force[-1, 0, 0] == pytest.approx(6e3, rel=0.02)
    assert np.all(np.abs(ep.force) <= 12e3 * (1 + 1e-9))


def test_damaged_shipped_gains_are_named(tmp_path, monkeypatch):
    """A hand-edited gains file gave json's bare JSONDecodeError or a KeyError."""
    import agents.base

    (tmp_path / "gains").mkdir()
    monkeypatch.setattr(agents.base.resources, "files", lambda _: tmp_path)
    path = tmp_path / "gains" / "pid-secondary-ideal.json"
    for text, message in (
        ('{"gains": {"secondary": ', "pid-secondary-ideal.json: not readable tuned gains"),
        (  # json keeps the later of two equal keys unsaid
            '{"gains": {"secondary": {"kp": 1, "ki": 2, "kd": 0, "kp": 3}}}',
            r"not readable tuned gains \(the key 'kp' is given twice in one object\)",
        ),
        ('{"secondary": {"kp": 1}}', "pid-secondary-ideal.json: tuned gains need a 'gains'"),
    ):
        path.write_text(text)
        with pytest.raises(ValueError, match=message) as raised:
            make_controller("pid", env_for())
        assert "restore it (git checkout agents/gains) or tune anew: " in str(raised.value)
    own = tmp_path / "own"  # a --gains-dir: the repository has no copy to restore
    own.mkdir()
    (own / "pid-secondary-ideal.json").write_text('{"gains": ')
    with pytest.raises(ValueError, match="not readable tuned gains") as raised:
        load_gains("pid", "secondary", "ideal", own)
    assert "git checkout" not in str(raised.value)
    assert str(raised.value).endswith(
        "tune anew: python -m agents.tune --controller pid --placement secondary --actuator "
        f"ideal --write-gains --gains-dir {own}"
    )
    read_text = Path.read_text  # a file that cannot be read (root reads any): no traceback

    def denied(self, *args, **kwargs):
        if self.parent == own:
            raise PermissionError(13, "Permission denied", str(self))
        return read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", denied)
    with pytest.raises(ValueError, match=r"pid-secondary-ideal.json: cannot read tuned gains \("):
        load_gains("pid", "secondary", "ideal", own)


def test_tuning_on_a_profile_runs_its_episodes_along_it(tmp_path, capsys, monkeypatch):
    """--track FILE.csv: the objective's episodes start at random along the section (as
    train.py's do): the shipped PID's return there is the trial's; --write-gains into
    the shipped gains is refused, naming the profile; --profile-start elsewhere, too."""
    import shutil

    from agents.base import load_gains
    from agents.tune import TUNING_SEED_OFFSET, main, train_seeds

    root = Path(__file__).resolve().parent.parent
    shutil.copy(root / "examples" / "fra4_synthetic_section.csv", tmp_path / "section.csv")
    monkeypatch.chdir(tmp_path)  # the default storage, named for the profile, goes here
    common = ("--controller", "pid", "--placement", "secondary", "--trials", "2")
    common += ("--episodes", "2", "--seconds", "2", "--polish", "0")
    main([*common, "--track", "section.csv", "--write-gains", "--gains-dir", "mine"])
    record = json.loads((tmp_path / "mine" / "pid-secondary-ideal.json").read_text())
    assert record["env"]["profile_start"] == "random"
    assert record["env"]["track"] == str(tmp_path / "section.csv")
    assert any(
        p.name.startswith("pid-secondary-ideal-section-") for p in Path("runs/tune").iterdir()
    )
    shipped = load_gains("pid", "secondary", "ideal")["gains"]
    returns = {}
    for start in ("random", 0.0):
        kw = {"track": "section.csv", "profile_start": start, "episode_seconds": 2.0}
        pid = PIDController.from_env(env_for(**kw), gains=shipped)
        seeds = train_seeds(2, TUNING_SEED_OFFSET)
        returns[start] = float(np.mean(run_episodes(pid, kw, seeds, dense=False).returns))
    assert record["started_from"][0]["mean_return"] == pytest.approx(returns["random"], rel=1e-9)
    assert returns["random"] != pytest.approx(returns[0.0], rel=1e-3)
    bad = call_main(capsys, main, *common, "--track", "section.csv", "--write-gains")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert f"the profile {tmp_path / 'section.csv'} here" in bad.stderr
    bad = call_main(capsys, main, *common, "--profile-start", "5")
    assert bad.returncode == 2 and "--profile-start has no effect on 'random'" in bad.stderr
    bad = call_main(capsys, main, *common, "--track", "nowhere.csv")
    assert bad.returncode == 2 and "'nowhere.csv' does not exist" in bad.stderr


def test_tuning_on_another_line_is_that_line_s_and_keeps_off_the_shipped_gains(tmp_path, capsys):
    """--spectrum german-high --speed 40: the objective's tracks are that line's (its
    returns those of a rougher track), the gains file records it, and --write-gains
    without a --gains-dir of their own is refused, naming the line."""
    from agents.tune import main

    common = ("--controller", "pid", "--placement", "secondary", "--trials", "2")
    common += ("--episodes", "1", "--seconds", "1", "--polish", "0")
    results = {}
    for line in ((), ("--spectrum", "german-high", "--speed", "40")):
        out = tmp_path / ("gh" if line else "fra4")
        storage = f"sqlite:///{tmp_path}/{out.name}.db"
        results[bool(line)] = main(
            [*common, *line, "--write-gains", "--gains-dir", str(out), "--storage", storage]
        )
        record = json.loads((out / "pid-secondary-ideal.json").read_text())
        assert record["env"].get("spectrum") == ("german-high" if line else None)
    rough, nominal = (results[k]["objective"]["mean_return"] for k in (True, False))
    assert rough < 5 * nominal < 0  # a far larger cost on German-high at 40 m/s
    line = ("--spectrum", "german-high", "--speed", "40")
    bad = call_main(capsys, main, *common, *line, "--write-gains")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert "spectrum german-high here, fra4 shipped; speed 40.0 here, 30.0 shipped" in bad.stderr
    bad = call_main(capsys, main, *common, "--track", "mixed", "--speed", "40")
    assert bad.returncode == 2 and "--speed has no effect on 'mixed' training tracks" in bad.stderr
    bad = call_main(capsys, main, *common, "--track", "mixed", "--write-gains")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert "(mixed tracks here, random tracks shipped; 1-s episodes here" in bad.stderr
    # the shipped line in 1-s episodes: each starts at rest, so the start weighs more
    bad = call_main(capsys, main, *common, "--write-gains")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert "(1-s episodes here, 10-s shipped)" in bad.stderr


def test_a_search_whose_every_trial_is_pruned_ends_in_a_message_not_a_traceback(tmp_path, capsys):
    """LQR on Sperling's weighting with both hydraulic actuators has no stabilising
    solution below the reward's own weights (weight_scale 1), and the shipped weight,
    the one trial of --trials 1 in each sampler's study, is 0.09: every trial is
    pruned. The tuner says why and what to do (it raised Optuna's "Record does not
    exist" before)."""
    from agents.tune import main

    args = ("--controller", "lqr", "--placement", "both", "--actuator", "hydraulic")
    args += ("--weighting", "Sperling", "--trials", "1", "--episodes", "1", "--polish", "0")
    args += ("--no-progress", "--storage", f"sqlite:///{tmp_path}/all-pruned.db")
    result = call_main(capsys, main, *args, "--write-gains", "--gains-dir", str(tmp_path / "g"))
    assert result.returncode == 1
    assert "no trial of lqr-both-hydraulic-random-" in result.stderr
    assert "no stabilising LQR solution" in result.stderr and "give more --trials" in result.stderr
    assert not (tmp_path / "g").exists()  # nothing written


def test_tuning_for_sperling_s_weighting_keeps_off_the_shipped_gains(tmp_path, capsys):
    """--weighting Sperling: the objective is the return on Sperling's B(f) (the shipped
    gains' return equals the PID's on that env, on the tuning seeds, and differs from
    its return on Wk's), the gains file records it, and --write-gains into the shipped
    gains is refused, naming the weighting."""
    from agents.base import load_gains
    from agents.tune import TUNING_SEED_OFFSET, main, train_seeds

    common = ("--controller", "pid", "--placement", "secondary", "--trials", "1")
    common += ("--episodes", "2", "--seconds", "1", "--polish", "0", "--no-progress")
    out, storage = tmp_path / "gains", f"sqlite:///{tmp_path}/sperling.db"
    mine = ("--weighting", "Sperling", "--write-gains", "--gains-dir", str(out))
    main([*common, *mine, "--storage", storage])
    record = json.loads((out / "pid-secondary-ideal.json").read_text())
    assert record["env"]["weighting"] == "Sperling"
    shipped = load_gains("pid", "secondary", "ideal")["gains"]
    returns = {}
    for weighting in ("Sperling", "Wk"):
        kw = {"track": "random", "episode_seconds": 1.0, "weighting": weighting}
        pid = PIDController.from_env(env_for(**kw), gains=shipped)
        seeds = train_seeds(2, TUNING_SEED_OFFSET)
        returns[weighting] = float(np.mean(run_episodes(pid, kw, seeds, dense=False).returns))
    started = record["started_from"][0]["mean_return"]
    assert started == pytest.approx(returns["Sperling"], rel=1e-9)
    assert started != pytest.approx(returns["Wk"], rel=1e-3)
    bad = call_main(capsys, main, *common, "--weighting", "Sperling", "--write-gains")
    assert bad.returncode == 2 and "would replace the shipped gains" in bad.stderr
    assert "weighting 'Sperling' here, 'Wk' shipped" in bad.stderr


def test_a_full_disk_at_the_gains_write_is_one_line_that_keeps_the_result(
    tmp_path, capsys, monkeypatch
):
    """The search's result is on stdout before the write; a disk full there (before, a
    traceback) says so, and where the study keeps its trials, so a second run of the
    same command, with room, writes the file without searching again."""
    import errno
    import os

    from conftest import call_main

    import agents.tune

    write = agents.tune.write_text_atomic

    def disk_full(path, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    storage = f"sqlite:///{tmp_path}/s.db"
    argv = ["--controller", "skyhook", "--placement", "secondary", "--trials", "2", "--polish"]
    argv += ["0", "--episodes", "1", "--seconds", "0.3", "--storage", storage, "--no-progress"]
    argv += ["--write-gains", "--gains-dir", str(tmp_path / "gains")]
    monkeypatch.setattr(agents.tune, "write_text_atomic", disk_full)
    res = call_main(capsys, agents.tune.main, *argv)
    path = tmp_path / "gains" / "skyhook-secondary-ideal.json"
    assert res.returncode == 1 and not path.exists()
    assert f"cannot write {path}: No space left on device; the result is the JSON" in res.stderr
    assert "study 'skyhook-secondary-ideal-random-" in res.stderr and storage in res.stderr
    printed = json.loads(res.stdout)
    monkeypatch.setattr(agents.tune, "write_text_atomic", write)
    res = call_main(capsys, agents.tune.main, *argv)
    assert res.returncode == 0 and json.loads(path.read_text())["gains"] == printed["gains"]
    assert json.loads(path.read_text())["trials"] == printed["trials"]  # no new trials
