import dataclasses
import functools
import json
import os
import re
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import (
    K3,
    M1,
    M2,
    M3,
    Servo,
    bogie_rates,
    call_main,
    exact_step_response,
    read_only_tempfile,
    reference_matrices,
    solved_ride,
)

import evaluate
import train
from agents.base import make_controller, observation_for
from agents.evaluation import METRICS, check_random_case, report, shock_counts, write_outputs
from agents.evaluation import evaluate as run_evaluation
from rail_env.comfort import vdv, weighted_rms
from rail_env.metrics import mean_ci95, ratio_ci95, settling_time
from rail_env.params import SuspensionLimits
from rail_env.scenarios import eval_seeds

ROOT = Path(__file__).resolve().parent.parent


def test_metric_of_a_sine():
    fs = 100.0
    t = np.arange(0, 100.0, 1 / fs)
    a = 0.5 * np.sin(2 * np.pi * 2.0 * t)
    assert weighted_rms(a, fs) == pytest.approx(0.5 * 0.531 / np.sqrt(2), rel=0.01)


def test_settling_time_of_a_decaying_oscillation():
    t = np.linspace(0, 10, 100001)
    zeta, wn = 0.1, 2 * np.pi
    x = 1 - np.exp(-zeta * wn * t) * np.cos(wn * np.sqrt(1 - zeta**2) * t)
    ts = settling_time(t, x, 1.0, 0.02)
    # envelope exp(-zeta wn t) = 0.02 bounds the settling time from above
    bound = np.log(50) / (zeta * wn)
    assert bound - 1.0 / np.sqrt(1 - zeta**2) < ts <= bound
    assert np.all(np.abs(x[t >= ts] - 1) <= 0.02)
    assert np.isnan(settling_time(t, np.sin(t), 1.0))
    gap = x.copy()
    gap[-10] = np.nan  # counted as inside the band, before: a record with a gap "settled"
    with pytest.raises(ValueError, match="must be finite"):
        settling_time(t, gap, 1.0)
    with pytest.raises(ValueError, match=r"final must be a finite value other than 0"):
        settling_time(t, x - 1, 0.0)  # a 0 % band: NaN, before
    with pytest.raises(ValueError, match="band must be a finite fraction > 0"):
        settling_time(t, x, 1.0, band=-0.02)
    with pytest.raises(ValueError, match=r"final must be a finite value other than 0, got True"):
        settling_time(t, x, True)  # taken as 1.0, before
    with pytest.raises(ValueError, match="start must be a finite time"):
        settling_time(t, x, 1.0, start=np.nan)  # a NaN time, before
    assert settling_time(t, x, np.float32(1.0)) == settling_time(t, x, 1.0)


def test_paired_ratio_interval_covers_the_true_ratio_95_percent_of_the_time():
    """The definition of a 95 % interval, by simulation: paired episodes where the policy
    is 20 % better in expectation, with track-to-track spread as large as evaluate.py's
    (8 episodes, 30 % in a_w) and 10 % policy noise on each."""
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(2000):
        reference = rng.lognormal(np.log(0.1), 0.3, 8)
        value = 0.8 * reference * np.exp(0.1 * rng.standard_normal(8) - 0.005)  # E = 0.8 ref
        ratio, half, n = ratio_ci95(value, reference)
        hits += abs(ratio - 0.8) <= half
    assert n == 8 and 0.93 <= hits / 2000 <= 0.965
    # pairing: an offset shared by both members of a pair does not widen the interval
    y = np.array([1.0, 5.0, 2.0, 9.0])
    assert ratio_ci95(0.5 * y, y)[1] == pytest.approx(0.0, abs=1e-12)
    assert mean_ci95(0.5 * y)[1] > 1.0
    assert ratio_ci95([1.0, np.nan, 2.0], [2.0, 1.0, 4.0])[::2] == (0.5, 2)
    with pytest.raises(ValueError, match="paired"):
        ratio_ci95([1.0, 2.0], [1.0])


def test_passive_transmissibility_from_random_tracks_is_that_of_equations_1_to_3():
    """The estimator of evaluate.py's transmissibility figure, on the passive bogie over
    random tracks, against the exact frequency response of the reference A matrix: within
    5 % and 0.05 rad over 0.5-10 Hz (the coach mode at 3.2 Hz included)."""
    import gymnasium as gym

    from agents.rollout import run_episodes
    from rail_env.metrics import transmissibility
    from rail_env.scenarios import train_seeds

    kw = {"placement": "secondary", "track": "random", "episode_seconds": 40.0}
    policy = make_controller("passive", gym.make("QuarterBogie-v0", **kw))
    ep = run_episodes(policy, kw, train_seeds(8, 5000))
    f, h, coherence = transmissibility(ep.track, ep.state[:, :, 0], 1.0 / ep.dt, nperseg=1024)
    a, b = reference_matrices()
    band = (f >= 0.5) & (f <= 10.0)
    exact = np.array([np.linalg.solve(2j * np.pi * fk * np.eye(6) - a, b)[0] for fk in f[band]])
    assert np.max(np.abs(np.abs(h[band]) / np.abs(exact) - 1)) < 0.05
    assert np.max(np.abs(np.angle(h[band] / exact))) < 0.05
    assert np.abs(exact).max() > 3.5 and coherence[band].min() > 0.95  # the resonance is in
    with pytest.raises(ValueError, match="paired"):
        transmissibility(np.zeros(10), np.zeros(11), fs=100.0)


def test_vdv_of_a_constant():
    fs, seconds, c = 50.0, 16.0, 0.3
    assert vdv(np.full(int(seconds * fs), c), fs, weighting=None) == pytest.approx(
        c * seconds**0.25
    )


def test_episodes_of_one_control_step_have_their_comfort_figures():
    """An episode of one step (``episode_seconds=dt``) holds one sample of the weighted
    acceleration: its RMS and peak are that sample's size, its VDV ``|a| dt^0.25``.
    train.py's validation and evaluate.py ended in a traceback on such a run ("at
    least 2 samples")."""
    import gymnasium as gym

    from agents.rollout import run_episodes

    kw = {"track": "random", "episode_seconds": 0.01}
    seeds = eval_seeds(2)
    episodes = run_episodes(
        make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, seeds
    )
    for i, seed in enumerate(seeds):  # the reference: one step of a single env
        env = gym.make("QuarterBogie-v0", **kw)
        env.reset(seed=seed)
        *_, truncated, info = env.step(np.zeros(1, np.float32))
        assert truncated
        size = abs(float(info["weighted_accel"]))
        assert episodes.weighted_rms_accel()[i] == pytest.approx(size, rel=1e-9)
        assert episodes.vdv()[i] == pytest.approx(size * 0.01**0.25, rel=1e-9)
        assert episodes.crest_factor()[i] == pytest.approx(1.0)
        assert np.isfinite(episodes.mtvv()[i])


def test_mean_ci95():
    mean, half, n = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert (mean, n) == (2.5, 4)
    assert half == pytest.approx(3.182446 * np.std([1, 2, 3, 4], ddof=1) / 2)
    assert mean_ci95([5.0]) == (5.0, 0.0, 1)


@pytest.fixture(scope="module")
def baselines():
    import gymnasium as gym

    import rail_env  # noqa: F401

    policies = {}
    for name in ("passive", "pid", "lqr"):
        kw = {"placement": "secondary", "observation": observation_for(name)}
        policies[name] = (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
    return run_evaluation(policies, "secondary", episodes=2, progress=False)


def test_every_controller_sees_the_same_tracks(baselines):
    for scenario in ("step", "bump", "random"):
        tracks = [baselines.episodes[c][scenario].track for c in baselines.episodes]
        for other in tracks[1:]:
            np.testing.assert_array_equal(tracks[0], other)
        assert np.ptp(tracks[0]) > 0


def test_passive_step_agrees_with_reference(baselines):
    # REFERENCE §1, scaled by the 10 mm amplitude; the step is at t = 0.5 s.
    ep = baselines.episodes["passive"]["step"]
    t, u = ep.time[:, 0], ep.state[:, 0, :3]
    for j, (peak, t_peak) in enumerate([(1.726, 0.147), (1.397, 0.137)]):
        assert u[:, j].max() == pytest.approx(0.01 * peak, rel=0.01)
        assert t[np.argmax(u[:, j])] - 0.5 == pytest.approx(t_peak, abs=0.01)
    # the wheel peaks 12 ms after the step: between two 10 ms samples
    assert 0.9 * 0.01783 < u[:, 2].max() <= 0.01783
    # Sampled every 10 ms, the settling times interpolated to REFERENCE's within 1 ms.
    for j, ts2, ts5 in ((0, 1.481, 1.152), (1, 1.291, 0.829)):
        assert settling_time(t, u[:, j], 0.01, 0.02, start=0.5) == pytest.approx(ts2, abs=1e-3)
        assert settling_time(t, u[:, j], 0.01, 0.05, start=0.5) == pytest.approx(ts5, abs=1e-3)
    settle = baselines.metrics["passive"]["step"]["settling_time"][0]
    assert settle == pytest.approx(1.481, abs=1e-3)


def test_wheel_load_and_stop_contact_of_the_passive_step(baselines):
    # dQ = k3 (t - u3) from the exact solution at the control instants; Q_static is the
    # weight of the quarter vehicle (Table I masses typed in conftest).
    ep = baselines.episodes["passive"]["step"]
    t = ep.time[:, 0]
    u3 = exact_step_response(t, 0.01, delay=0.5)[:, 2]
    dq = K3 * (np.where(t >= 0.5, 0.01, 0.0) - u3) / ((M1 + M2 + M3) * 9.81)
    measured = baselines.metrics["passive"]["step"]["max_wheel_load_change"][0]
    assert measured == pytest.approx(np.abs(dq).max(), rel=1e-4)
    # the largest is at the step itself, the wheel not yet moved: k3 A / Q_static, 10x;
    # the linear contact spring takes it (a real wheel would be lifted off after)
    assert measured == pytest.approx(K3 * 0.01 / ((M1 + M2 + M3) * 9.81), rel=1e-12)
    # after it the wheel overshoots the rail: its load falls by several times the static
    # one (a real wheel would have lifted off: the linear spring pulls it down)
    unloading = baselines.metrics["passive"]["step"]["max_wheel_unloading"][0]
    assert unloading == pytest.approx(max(-dq.min(), 0.0), rel=1e-4)
    assert unloading > 1.0 and dq.min() < -1.0
    random = baselines.metrics["passive"]["random"]
    assert np.all((random["max_wheel_load_change"] > 0.01) & (random["max_wheel_load_change"] < 1))
    assert np.all(random["max_wheel_unloading"] <= random["max_wheel_load_change"])
    assert np.all(random["max_wheel_unloading"] > 0.0)
    # the report says so under the step's table, and only there
    text = report(baselines, baselines.rows(), baselines.comparisons(), [])
    sections = {part.split("\n", 1)[0]: part for part in text.split("\n## ")[1:]}
    assert "A real wheel would lift off the rail" in sections["step"]
    assert "(passive, pid, lqr: max_wheel_unloading ≥ 100 %)" in sections["step"]
    assert "lift off" not in sections["random"] and "lift off" not in sections["bump"]
    # 10 mm strokes stay inside the 40 / 25 mm clearances: no stop contact anywhere
    for controller in baselines.metrics:
        for scenario in ("step", "bump", "random"):
            assert not baselines.metrics[controller][scenario]["stop_contact_time"].any()


def test_the_report_s_tables_are_in_the_units_their_headings_name(baselines, tmp_path):
    """mm, kN and % of the static load in the report, from the episodes' SI records:
    the PID's step row (one episode) and its random row (the mean of two); metrics.json
    holds the values in the units its meta names (m, N, a fraction of the static load)."""
    write_outputs(baselines, tmp_path, figures=False)
    data = json.loads((tmp_path / "metrics.json").read_text())
    values = {(r["controller"], r["scenario"], r["metric"]): r["mean"] for r in data["rows"]}
    text = (tmp_path / "report.md").read_text()
    sections = {part.split("\n", 1)[0]: part for part in text.split("\n## ")[1:]}
    weight = (M1 + M2 + M3) * 9.81  # N
    for scenario in ("step", "random"):
        lines = [line for line in sections[scenario].splitlines() if line.startswith("| ")]
        header = [cell.strip() for cell in lines[0].strip("|").split("|")]
        row = next(line for line in lines if line.startswith("| pid |"))
        cells = dict(zip(header, [c.strip() for c in row.strip("|").split("|")], strict=True))
        ep = baselines.episodes["pid"][scenario]
        u = ep.state[..., :3]
        expected = {
            "max_secondary_stroke (mm)": 1e3 * np.abs(u[..., 0] - u[..., 1]).max(axis=0),
            "max_primary_stroke (mm)": 1e3 * np.abs(u[..., 1] - u[..., 2]).max(axis=0),
            "rms_force (kN)": 1e-3 * np.sqrt(np.mean(ep.force[..., 0] ** 2, axis=0)),
            "max_force (kN)": 1e-3 * np.abs(ep.force[..., 0]).max(axis=0),
            "max_wheel_load_change (% of static)": (
                100 * np.abs(K3 * (ep.track - u[..., 2])).max(axis=0) / weight
            ),
        }
        json_units = {"mm": "m", "kN": "N", "% of static": "fraction of static"}
        json_scale = {"mm": 1e-3, "kN": 1e3, "% of static": 1e-2}
        for heading, each in expected.items():
            shown = float(cells[heading].split(" ± ")[0])  # 4 significant digits
            assert shown == pytest.approx(each.mean(), rel=1e-3), (scenario, heading)
            metric, unit = heading[:-1].split(" (", 1)
            assert data["meta"]["units"][metric] == json_units[unit]
            kept = values[("pid", scenario, metric)]
            assert kept == pytest.approx(json_scale[unit] * each.mean(), rel=1e-9)


def test_a_drawn_bogie_s_wheel_load_is_over_its_own_weight():
    """With bogies drawn per episode, dQ / Q_static is each bogie's own: dQ from Newton
    (the contact force is the only external one: the sum of m u''), over its weight."""
    import gymnasium as gym

    from agents.rollout import run_episodes

    kw = {"placement": "secondary", "track": "random", "randomize_params": True}
    ep = run_episodes(make_controller("pid", gym.make("QuarterBogie-v0", **kw)), kw, [0, 1, 2])
    masses = np.array([[p[f"{m}_mass"] for m in ("coach", "frame", "wheelset")] for p in ep.params])
    assert np.ptp(masses[:, 0]) > 500.0  # kg: the coaches differ
    newton = np.einsum("kim,im->ki", ep.accel, masses) / (9.81 * masses.sum(axis=1))
    np.testing.assert_allclose(ep.wheel_load_changes(), newton, rtol=1e-9, atol=1e-12)
    nominal = np.einsum("kim,m->ki", ep.accel, [M1, M2, M3]) / (9.81 * (M1 + M2 + M3))
    assert np.abs(ep.wheel_load_changes() - nominal).max() > 0.01 * np.abs(newton).max()


def test_stop_contact_time_counts_the_steps_beyond_a_clearance():
    import gymnasium as gym

    from agents.rollout import run_episodes

    kw = {"placement": "secondary", "track": "step", "step_amplitude": 0.12}
    big = run_episodes(make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, [0])
    limits = SuspensionLimits()
    beyond = np.abs(big.strokes()[:, 0]) > [limits.secondary_clearance, limits.primary_clearance]
    assert big.stop_contact_time()[0] == pytest.approx(beyond.any(axis=1).sum() * 0.01)
    assert big.stop_contact_time()[0] > 0.05


def test_the_report_opens_with_a_summary_of_a_w_cost_and_stop_contact(baselines):
    text = report(baselines, baselines.rows(), baselines.comparisons(), [])
    summary = text.split("## Summary\n", 1)[1].split("\n## ", 1)[0]
    assert text.index("## Summary") < text.index("## step")
    rows = {
        line.split(" | ")[0].strip("| "): line.strip("| ").split(" | ")[1:]
        for line in summary.splitlines()
        if line.startswith("| ") and not line.startswith("| controller")
    }
    assert set(rows) == {"passive", "pid", "lqr"}
    m = baselines.metrics
    for name, cells in rows.items():
        assert len(cells) == 2 * 3  # no LQG here: no column of its cost ratio
        for i, scenario in enumerate(("step", "bump", "random")):
            a_w = m[name][scenario]["weighted_rms_accel"]
            a_w_cell, vs_pid = cells[2 * i : 2 * i + 2]
            assert a_w_cell == f"{a_w.mean():.4g}"
            gain = 100 * (1 - a_w.mean() / m["pid"][scenario]["weighted_rms_accel"].mean())
            assert vs_pid.split(" ±")[0] == f"{gain:+.1f} %"
    assert "| random: a_w (m/s²) | vs PID |\n" in summary and "cost / LQG" not in summary
    assert "its reduction against the PID's, on the same tracks" in summary
    assert "cost / LQG" not in text.split("## random", 1)[1].split("\n\n")[1]  # full table
    closing = text.rstrip().split("\n")[-1]
    assert '"a_w vs passive" and "a_w vs PID" are the reductions of the weighted' in closing
    assert '"MTVV vs PID" that of its worst 1-s' in closing and "LQG" not in closing
    assert "The intervals of these 3 columns are paired" in closing
    # the passive bogie is worse than the PID everywhere; paired interval over 2 tracks
    assert rows["passive"][5].startswith("-") and " ± " in rows["passive"][5]
    assert "No controller touched a bump stop" in summary
    assert "How the comfort figures are taken: a_w" in text and "ideal anti-aliasing" in text
    # The random tracks' mean Wz of each controller, placed between the marks of
    # Sperling's scale (REFERENCE §2); not the step's or the bump's transients
    marks = [1, 2, 2.5, 3, 3.25, 3.5, 4]
    (line,) = [x for x in summary.splitlines() if x.startswith("Mean Sperling Wz")]
    assert line.startswith("Mean Sperling Wz (random) on Sperling's scale: ")
    groups = line.removeprefix("Mean Sperling Wz (random) on Sperling's scale: ").rstrip(".")
    placed = {
        entry: place
        for place, names in (g.split(": ") for g in groups.split("; "))
        for entry in names.split(", ")
    }
    assert len(placed) == len(rows)
    for name in rows:
        wz = m[name]["random"]["sperling_wz"].mean()
        low = max(x for x in marks if x < wz)  # none of these ride at a mark or past 4
        high = min(x for x in marks if x > wz)
        place = placed[f"{name} {wz:.2f}"]  # two decimals each: 2.00, not 2
        assert place.startswith(f"between {low:g} (") and f" and {high:g} (" in place, place
    # each active controller's mean power on the random tracks, most first; not passive's
    (line,) = [x for x in summary.splitlines() if x.startswith("Mean power")]
    power = {n: m[n]["random"]["actuator_power"].mean() for n in rows if n != "passive"}
    said = ", ".join(f"{n} {w:.3g}" for n, w in sorted(power.items(), key=lambda x: -x[1]))
    assert line == f"Mean power the actuators draw (random), W: {said}."


def test_the_summary_names_the_controllers_on_the_bump_stops():
    import gymnasium as gym

    policies = {}
    for name in ("passive", "lqg"):
        kw = {"placement": "secondary", "observation": observation_for(name)}
        policies[name] = (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
    # a 0.12 m step compresses the passive secondary beyond its 40 mm clearance
    result = run_evaluation(policies, "secondary", episodes=1, step_amplitude=0.12, progress=False)
    contact = {n: result.metrics[n]["step"]["stop_contact_time"][0] for n in policies}
    assert contact["passive"] > 0
    text = report(result, result.rows(), result.comparisons(), [])
    summary = text.split("## Summary\n", 1)[1].split("\n## ", 1)[0]
    assert "On the bump stops (the strokes' limits): passive (step 1 of 1 episodes" in summary
    assert ("lqg (step 1 of 1" in summary) == (contact["lqg"] > 0)
    assert "| lqg |" in summary and "| 1.00 |" in summary  # LQG over itself
    assert "vs PID" not in summary and "the episode cost over LQG's, on the same" in summary
    # the closing paragraph explains the columns given, and only those
    closing = text.rstrip().split("\n")[-1]
    assert closing.startswith("Intervals are 95 % Student-t intervals over episodes; ")
    assert '"a_w vs passive" is the reduction of' in closing and "MTVV" not in closing
    assert '"cost / LQG" is the episode cost' in closing and "MPC is" not in closing
    assert "The intervals of these 2 columns are paired" in closing


def test_the_summary_says_the_passive_hydraulic_bogie_is_locked(baselines):
    """With the servo's valve closed the cylinder locks the secondary: the passive row
    rides stiffer than the passive bogie on the same tracks, and the summary says what
    that row is; on the ideal actuator it does not."""
    import gymnasium as gym

    kw = {"placement": "secondary", "actuator": "hydraulic"}
    passive = make_controller("passive", gym.make("QuarterBogie-v0", **kw))
    result = run_evaluation({"passive": (passive, kw)}, "secondary", episodes=2, progress=False)
    locked = result.metrics["passive"]["random"]["weighted_rms_accel"]
    free = baselines.metrics["passive"]["random"]["weighted_rms_accel"]  # the same tracks
    assert np.all(locked > 1.3 * free)
    text = report(result, result.rows(), result.comparisons(), [])
    summary = text.split("## Summary\n", 1)[1].split("\n## ", 1)[0]
    assert "the hydraulic servo with its valve closed: a cylinder so closed locks" in summary
    assert "episodes (the full tables below).\n\n| controller | step: a_w (m/s²) | bump" in summary
    assert "The intervals of this column are paired" in text  # its one: vs passive
    plain = report(baselines, baselines.rows(), baselines.comparisons(), [])
    assert "valve closed" not in plain


def test_improvement_is_measured_against_passive(baselines):
    rows = {(r["controller"], r["scenario"], r["metric"]): r for r in baselines.rows()}
    assert (
        rows[("pid", "random", "weighted_rms_accel")]["mean"]
        < rows[("passive", "random", "weighted_rms_accel")]["mean"]
    )
    assert rows[("passive", "random", "rms_force")]["mean"] == 0.0
    assert rows[("passive", "random", "actuator_power")]["mean"] == 0.0
    pid_power = rows[("pid", "random", "actuator_power")]["mean"]
    assert pid_power > max(0.0, rows[("pid", "random", "net_actuator_power")]["mean"])
    assert rows[("pid", "random", "weighted_rms_accel")]["n"] == 2


def test_mtvv_and_iso_2631_s_note_on_shocks(baselines):
    """A 10-s episode is ten whole 1-s windows whose mean square is a_w's, so no MTVV is
    below a_w; the paper's step is a shock by ISO 2631-1's ratio (its transient lasts
    about 2 s of the 10), and the report says so."""
    for name, by_scenario in baselines.metrics.items():
        for scenario, m in by_scenario.items():
            assert np.all(m["mtvv"] >= m["weighted_rms_accel"] * (1 - 1e-12)), (name, scenario)
            assert np.all(m["crest_factor"] >= m["mtvv"] / m["weighted_rms_accel"] - 1e-9)
    step = baselines.metrics["passive"]["step"]
    assert step["mtvv"][0] / step["weighted_rms_accel"][0] > 2.0
    assert shock_counts(baselines, "step") == {name: (1, 1) for name in baselines.metrics}
    text = report(baselines, baselines.rows(), baselines.comparisons(), [])
    assert "ISO 2631-1 (6.2.1, 6.3.3) calls for its additional methods here" in text
    assert "| controller | weighted_rms_accel (m/s²) |" in text and "mtvv (m/s²)" in text


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    config = root / "tiny.yml"
    config.write_text(
        yaml.safe_dump(
            {
                "default": {
                    "n_steps": 64,
                    "batch_size": 64,
                    "n_epochs": 1,
                    "policy_kwargs": {"net_arch": [8]},
                    "normalize": {"norm_obs": True, "norm_reward": True},
                    "env": {"episode_seconds": 1.0},
                }
            }
        )
    )
    return train.main(
        [
            "--placement",
            "secondary",
            "--out",
            str(root / "ppo-secondary-ideal-s0"),
            "--config",
            str(config),
            "--timesteps",
            "512",
            "--n-envs",
            "4",
            "--eval-episodes",
            "1",
            "--evaluations",
            "1",
            "--no-progress",
        ]
    )


def test_the_run_may_be_given_as_the_argument(tiny_run, tmp_path, capsys):
    """``evaluate.py RUN`` is ``evaluate.py --model RUN`` (as train.py's last line
    prints it); the run twice, as both, is a usage error."""
    import json

    argv = ["--controllers", "passive,ppo", "--episodes", "1", "--no-figures", "--no-progress"]
    rows = []
    for given in ([str(tiny_run)], ["--model", str(tiny_run)]):
        out = tmp_path / f"eval-{len(rows)}"
        res = call_main(capsys, evaluate.main, *given, *argv, "--out", str(out))
        assert res.returncode == 0, res.stderr
        rows.append(json.loads((out / "metrics.json").read_text())["rows"])
    assert rows[0] == rows[1] and {r["controller"] for r in rows[0]} == {"passive", "ppo"}
    res = call_main(capsys, evaluate.main, str(tiny_run), "--model", str(tiny_run), *argv)
    assert res.returncode == 2 and "give the run once" in res.stderr


def test_end_to_end_with_a_tiny_model(tiny_run, tmp_path, capsys):
    profile = tmp_path / "joint.csv"
    x = np.arange(0.0, 90.0, 0.1)
    dip = -0.004 * np.exp(-(((x - 45.0) / 1.0) ** 2))
    np.savetxt(profile, np.c_[x, dip], delimiter=",", header="distance,level", comments="")
    out = evaluate.main(
        [
            "--placement",
            "secondary",
            "--model",
            str(tiny_run),
            "--episodes",
            "2",
            "--out",
            str(tmp_path / "eval"),
            "--no-progress",
            "--profile",
            str(profile),
        ]
    )
    for name in (
        "metrics.json",
        "metrics.csv",
        "report.md",
        "step_displacement.png",
        "step_velocity.png",
        "step_acceleration.png",
        "accel_psd.png",
        "transmissibility.png",
        "comfort_bars.png",
        "comfort_power.png",
        "force_history.png",
        "profile_joint_30.png",
    ):
        assert (out / name).is_file(), name
    data = json.loads((out / "metrics.json").read_text())
    assert {"controller", "scenario", "metric", "mean", "ci95", "n"} <= set(data["rows"][0])
    controllers = {r["controller"] for r in data["rows"]}
    assert controllers == {"passive", "pid", "skyhook", "lqr", "lqg", "mpc", "ppo"}
    assert {r["metric"] for r in data["rows"]} == set(METRICS)
    assert data["meta"]["units"]["actuator_power"] == "W"
    assert "fra4 @ 30 m/s" in data["meta"]["scenarios"]["random"]
    joint = data["meta"]["scenarios"]["profile:joint@30"]  # 90 m: with a caveat
    assert "3.0 s (1 episode); its PSD is nearest" in joint and "under 1 km" in joint
    profile_rows = [r for r in data["rows"] if r["scenario"] == "profile:joint@30"]
    assert {r["n"] for r in profile_rows if r["metric"] == "weighted_rms_accel"} == {1}
    assert {r["controller"] for r in profile_rows} == controllers
    report = (out / "report.md").read_text()
    assert "![step_displacement](step_displacement.png)" in report and "| ppo |" in report
    assert "| actuator_power (W) | net_actuator_power (W) |" in report
    figures = report.split("\n![")[1:]  # each with its caption, below it
    assert len(figures) == 9, figures
    assert all(f.split("\n")[1] == "" and len(f.split("\n")[2]) > 40 for f in figures)
    assert "profile joint at 30 m/s" in figures[-1]
    # the FRA band's shortest wavelength, 1.524 m, at the fastest random case, fra5 @ 40 m/s
    assert f"({40 / 1.524:.1f} Hz for the fastest here)" in report
    assert "observation: 'sensors' for passive, pid, skyhook, lqg, mpc, ppo; 'full' for lqr" in (
        report
    )
    # the relative columns say what metrics.json says (random tracks)
    mean = {
        (r["controller"], r["metric"]): r["mean"] for r in data["rows"] if r["scenario"] == "random"
    }
    section = report.split("## random")[1].split("##")[0].split("By line")[0]  # its table
    cells = {
        line.split("|")[1].strip(): [c.strip() for c in line.split("|")[-5:-1]]
        for line in section.splitlines()
        if line.startswith("| ") and "controller" not in line
    }
    assert cells["pid"][1] == cells["pid"][2] == "+0.0 %" and cells["lqg"][3] == "1.00"
    # ratios of the means; their paired intervals as metrics.json gives them
    compared = data["meta"]["comparisons"]["random"]["ppo"]
    ratio = mean[("ppo", "return")] / mean[("lqg", "return")]
    assert compared["cost_over_lqg"][0] == pytest.approx(ratio, rel=1e-12)
    assert cells["ppo"][3] == f"{ratio:.2f} ± {compared['cost_over_lqg'][1]:.2g}"
    # 1-s episodes, 1-s MTVV window: the running RMS at the end is the episode's a_w
    assert mean[("ppo", "mtvv")] == pytest.approx(mean[("ppo", "weighted_rms_accel")], rel=1e-9)
    mtvv_gain = 1 - mean[("ppo", "mtvv")] / mean[("pid", "mtvv")]
    assert compared["mtvv_vs_pid"][0] == pytest.approx(mtvv_gain, rel=1e-9)
    assert cells["ppo"][2].startswith(f"{100 * mtvv_gain:+.1f} %")
    gain = 100 * (1 - mean[("ppo", "weighted_rms_accel")] / mean[("pid", "weighted_rms_accel")])
    assert 100 * compared["a_w_vs_pid"][0] == pytest.approx(gain, rel=1e-12)
    half = 100 * compared["a_w_vs_pid"][1]
    assert half > 0 and cells["ppo"][1] == f"{gain:+.1f} % ± {half:.2g}"
    assert data["meta"]["comparisons"]["step"]["ppo"]["a_w_vs_pid"][1] == 0.0  # one episode
    # the last line printed says the same in words
    last = capsys.readouterr().out.strip().splitlines()[-1]
    side = "below" if gain >= 0 else "above"
    assert last == (
        f"held-out random tracks: PPO a_w {mean[('ppo', 'weighted_rms_accel')]:.4f} m/s², "
        # the shipped PID was tuned on 10-s episodes, the tiny run trained on 1-s ones
        f"{abs(gain):.1f} % (± {half:.1f}, paired 95 %) {side} the PID (tuned on other "
        "tracks)'s "
        f"{mean[('pid', 'weighted_rms_accel')]:.4f} (LQG {mean[('lqg', 'weighted_rms_accel')]:.4f})"
    )


def test_the_headline_of_one_track_gives_no_interval():
    """With one random track there is no spread to give (it printed "± 0.0")."""
    import gymnasium as gym

    policies = {}
    for name, controller in (("pid", "pid"), ("ppo", "skyhook")):  # a stand-in for PPO
        policies[name] = (make_controller(controller, gym.make("QuarterBogie-v0")), {})
    result = run_evaluation(policies, "secondary", episodes=1, progress=False)
    line = evaluate.headline(result)
    assert "(one track: no interval)" in line and "±" not in line, line
    assert "below the tuned PID's" in line or "above the tuned PID's" in line
    elsewhere = evaluate.headline(result, pid_tuned_elsewhere=True)
    assert "the PID (tuned for another env)'s" in elsewhere and "tuned PID" not in elsewhere


def run_cli(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_ctrl_c_ends_evaluate_py_with_a_line_not_a_traceback(tmp_path, stop):
    """Ctrl-C, or a SIGTERM (which ended Python at once, before): one line, exit
    128 + the signal's number, and no folder left behind."""
    import signal
    import threading

    stop = getattr(signal, stop)

    args = ["--placement", "secondary", "--controllers", "mpc", "--episodes", "1000"]
    args += ["--out", str(tmp_path / "eval")]
    proc = subprocess.Popen(
        # -X faulthandler: a hang below dumps every thread's stack on SIGABRT
        [sys.executable, "-X", "faulthandler", str(ROOT / "evaluate.py"), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(1), "")))
    reader.start()
    deadline = time.time() + 120
    while "evaluating:" not in "".join(err):  # the episodes have started
        assert time.time() < deadline and proc.poll() is None, "".join(err)
        time.sleep(0.2)
    proc.send_signal(stop)
    try:
        code = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)  # its stacks, and not left running the evaluation
        proc.wait()
        reader.join(timeout=10)
        pytest.fail(
            f"evaluate.py ran on 60 s after {stop.name}; its stderr:\n{''.join(err)[-6000:]}"
        )
    assert code == 128 + stop
    reader.join(timeout=10)
    text = "".join(err)
    by = " by SIGTERM" if stop == signal.SIGTERM else ""
    assert f"evaluate.py: interrupted{by}; an evaluation writes its files only once" in text
    assert "Traceback" not in text and not (tmp_path / "eval").exists()


def test_without_a_model_ppo_is_skipped_and_explained(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    res = call_main(
        capsys,
        evaluate.main,
        "--placement",
        "primary",
        "--controllers",
        "passive,ppo",
        "--episodes",
        "1",
        "--no-progress",
    )
    assert res.returncode == 0, res.stderr
    assert "PPO skipped" in res.stderr and "python train.py --placement primary" in res.stderr
    assert (tmp_path / "runs" / "eval-primary" / "metrics.json").is_file()
    # PPO alone, and no run: a usage error (a ValueError traceback, before), nothing made
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    res = call_main(capsys, evaluate.main, "--placement", "both", "--controllers", "ppo")
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "nothing to evaluate once PPO is skipped" in res.stderr
    assert list((tmp_path / "elsewhere").iterdir()) == []


def test_bad_inputs(tiny_run, tmp_path, capsys, monkeypatch):
    res = run_cli("--placement", "secondary", "--controllers", "pid,fuzzy")  # a real process
    assert res.returncode == 2 and "unknown controller(s) ['fuzzy']" in res.stderr
    assert "usage:" in res.stderr and "Traceback" not in res.stderr
    here = functools.partial(call_main, capsys, evaluate.main)
    res = here("--placement", "both", "--model", str(tiny_run), "--no-progress")
    assert res.returncode == 2 and "trained for placement 'secondary', not 'both'" in res.stderr
    res = here("--placement", "secondary", "--model", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "does not exist" in res.stderr
    broken = tmp_path / "broken"  # a run whose config.yaml was damaged
    broken.mkdir()
    for name in ("model.zip", "vecnormalize.pkl"):
        (broken / name).write_bytes((tiny_run / name).read_bytes())
    for text, message in (
        ("env: [placement", "config.yaml is not valid YAML"),
        ("- 1\n- 2\n", "config.yaml is not a run's configuration: it needs the mapping 'env'"),
        ("\udcff", "config.yaml is not UTF-8 text (invalid start byte at byte 0; train.py"),
    ):
        (broken / "config.yaml").write_text(text, errors="surrogateescape")  # \udcff: 0xff
        res = here("--model", str(broken), "--no-progress")
        assert res.returncode == 2 and message in res.stderr, res.stderr
    good = (tiny_run / "config.yaml").read_text()
    for edit, message in (  # an env argument edited in: a TypeError traceback, before
        ("env:\n  bogus_kw: 3\n", "config.yaml: its env arguments: unknown argument(s)"),
        ("env:\n  dt: -0.01\n", "config.yaml: its env arguments: dt must be"),
        (  # a second value of an edited key: the later one was kept unsaid
            "env:\n  dt: 0.005\n  dt: 0.01\n",
            "found the key 'dt' a second time (the first is on line",
        ),
    ):
        (broken / "config.yaml").write_text(good.replace("env:\n", edit, 1))
        res = here("--model", str(broken), "--no-progress")
        assert res.returncode == 2 and message in res.stderr, res.stderr
    with pytest.raises(SystemExit) as stop:  # below the held-out block: training seeds
        evaluate.parse_args(["--placement", "secondary", "--seed", "-5"])
    assert stop.value.code == 2
    for empty in (",,", ""):  # "unknown []", and for "" the preview MPC's error, before
        res = here("--placement", "secondary", "--controllers", empty)
        assert res.returncode == 2 and "--controllers names none" in res.stderr, res.stderr
    assert evaluate.parse_args(["--placement", "secondary", "--controllers", "pid,PID"]).names == [
        "pid"
    ]
    assert evaluate.parse_args(["--placement", "secondary", "--controllers", "PID, LQG"]).names == [
        "pid",
        "lqg",
    ]
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    res = here("--placement", "secondary", "--out", str(a_file))  # before any episode
    assert res.returncode == 2 and "is a file, not a folder" in res.stderr
    assert a_file.read_text() == "mine"
    # A folder that cannot be made: a usage error before the episodes (a traceback after
    # all of them, before); a Ctrl-C in them leaves no folder where there was none
    monkeypatch.setattr(evaluate, "evaluate", lambda *a, **k: pytest.fail("episodes run"))
    res = here("--placement", "secondary", "--out", str(a_file / "eval"))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"--out {a_file / 'eval'}: cannot make a folder there (Not a directory)" in res.stderr

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "evaluate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        evaluate.main(["--placement", "secondary", "--out", str(tmp_path / "new"), "--no-progress"])
    assert not (tmp_path / "new").exists()
    monkeypatch.undo()
    for height in ("nan", "inf", "0"):  # a traceback from the step's track, before
        res = here("--placement", "secondary", "--step-amplitude", height)
        assert res.returncode == 2 and "--step-amplitude must be a finite height" in res.stderr
        assert "Traceback" not in res.stderr
    with pytest.raises(ValueError, match="must be >= 0"):
        eval_seeds(3, -1)


def test_a_model_alone_gives_placement_and_env(tiny_run, tmp_path, monkeypatch, capsys):
    """`evaluate.py --model RUN` needs no --placement; the baselines then run in the run's
    env (its 1-s episodes) even without ppo, and a partial evaluation is not written over
    the run's own <run>/eval."""
    monkeypatch.chdir(tmp_path)
    out = evaluate.main(
        ["--model", str(tiny_run), "--controllers", "passive", "--episodes", "1", "--no-progress"]
    )
    assert out.resolve() == (tmp_path / "runs" / "eval-secondary").resolve()
    meta = json.loads((out / "metrics.json").read_text())["meta"]
    assert meta["placement"] == "secondary" and set(meta["env"]) == {"passive"}
    assert meta["env"]["passive"]["episode_seconds"] == 1.0
    assert (meta["seed_offset"], meta["episodes_per_scenario"]) == (0, 1)
    assert any("PPO itself not evaluated" in note for note in meta["notes"])
    env_line = next(x for x in (out / "report.md").read_text().splitlines() if "**env**" in x)
    assert "placement='secondary'" in env_line and "episode_seconds=1.0" in env_line
    for argv, message in (
        ([], "give --placement"),
        (["--model", str(tmp_path / "nowhere")], "does not exist"),
        (["--model", str(tmp_path / "nowhere.zip")], "does not exist"),
        (["--model", str(tiny_run / "command.txt")], "is a file, not a run folder"),
        (["--model", str(tiny_run), "--placement", "primary"], "leave out --placement"),
    ):
        with pytest.raises(SystemExit) as stop:
            evaluate.parse_args(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err, argv


def test_the_newest_run_is_one_of_the_actuator_asked(tiny_run, tmp_path, monkeypatch, capsys):
    """`--placement secondary --actuator X` evaluates the newest secondary run trained for
    X, not the newest secondary run; a --model of another actuator is a usage error."""
    import shutil

    runs = tmp_path / "runs"
    ideal = shutil.copytree(tiny_run, runs / "ppo-secondary-ideal-s0")
    servo = shutil.copytree(tiny_run, runs / "ppo-secondary-hydraulic-s0")
    config = yaml.safe_load((servo / "config.yaml").read_text())
    config["env"]["actuator"] = "hydraulic"
    (servo / "config.yaml").write_text(yaml.safe_dump(config))
    later = (ideal / "model.zip").stat().st_mtime + 10
    os.utime(servo / "model.zip", (later, later))
    assert evaluate.newest_run("secondary", root=runs) == servo
    assert evaluate.newest_run("secondary", "ideal", root=runs) == ideal
    assert evaluate.newest_run("secondary", "lag", root=runs) is None
    monkeypatch.chdir(tmp_path)
    res = call_main(
        capsys, evaluate.main, "--placement", "secondary", "--actuator", "lag",
        "--controllers", "passive,ppo", "--episodes", "1", "--no-progress",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "no trained model for placement 'secondary', actuator 'lag'" in res.stderr
    assert "python train.py --placement secondary --actuator lag" in res.stderr
    with pytest.raises(SystemExit) as stop:
        evaluate.parse_args(["--model", str(servo), "--actuator", "ideal"])
    err = capsys.readouterr().err
    assert stop.value.code == 2
    assert "trained for actuator 'hydraulic', not 'ideal'; leave out --actuator" in err


def test_a_damaged_model_is_a_usage_error(tiny_run, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_bytes((tiny_run / "config.yaml").read_bytes())
    zipfile.ZipFile(run / "model.zip", "w").close()  # a zip, but not SB3's
    res = call_main(capsys, evaluate.main, "--model", str(run), "--controllers", "ppo")
    assert res.returncode == 2 and "model.zip: not a readable SB3 PPO model" in res.stderr
    assert "Traceback" not in res.stderr


def test_a_checkpoint_is_evaluated_beside_the_run(tiny_run, capsys):
    """`--model <run>/checkpoints/ppo_<N>_steps.zip` takes the run's env and the
    checkpoint's own statistics, and writes <run>/eval-ppo_<N>_steps, not <run>/eval."""
    checkpoint = sorted((tiny_run / "checkpoints").glob("ppo_*_steps.zip"))[0]
    out = evaluate.main(
        ["--model", str(checkpoint), "--controllers", "ppo", "--episodes", "1", "--no-progress"]
    )
    assert out == tiny_run / f"eval-{checkpoint.stem}"
    meta = json.loads((out / "metrics.json").read_text())["meta"]
    assert meta["placement"] == "secondary"
    steps = checkpoint.stem.split("_")[1]
    assert f"PPO model: {checkpoint} ({int(steps):,} steps; statistics " in meta["notes"][0]
    assert meta["notes"][0].endswith("; trained on random tracks, fra4 at 30 m/s)")  # ppo.yml's
    assert f"ppo_vecnormalize_{steps}_steps.pkl;" in meta["notes"][0]
    assert evaluate.eval_folder(tiny_run) == tiny_run / "eval"
    assert evaluate.eval_folder(tiny_run / "model.zip") == tiny_run / "eval-model"


def test_a_run_stopped_short_of_its_budget_is_noted(tiny_run, tmp_path, capsys):
    import shutil

    assert evaluate.stopped_short(tiny_run) == ""  # finished: 512 of 512 steps
    run = tmp_path / "ppo-secondary-ideal-s0"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns("eval*"))
    config = run / "config.yaml"  # as if Ctrl-C had stopped a run of 2,048 steps
    config.write_text(config.read_text().replace("timesteps: 512", "timesteps: 2048"))
    call_main(capsys, evaluate.main, "--model", str(run), "--controllers", "ppo", "--episodes", "1")
    meta = json.loads((run / "eval" / "metrics.json").read_text())["meta"]
    assert (
        f"The run {run} is at 512 of its 2,048 steps (interrupted, or still training)"
        in meta["notes"][1]
    )
    assert f"python train.py --resume {run} finishes an interrupted one" in meta["notes"][1]


def test_a_run_trained_by_other_code_is_noted_and_the_evaluation_keeps_its_own(
    tiny_run, tmp_path, capsys, monkeypatch
):
    import shutil

    import agents.evaluation
    import agents.provenance

    now = {"project": "0.1.0", "git_commit": "c" * 40, "git_dirty": False, "python": "3"}
    for module in (agents.provenance, agents.evaluation):  # this process's code, as if
        monkeypatch.setattr(module, "code_version", lambda: {**now, "packages": {}})
    run = tmp_path / "ppo-secondary-ideal-s0"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns("eval*"))
    argv = ["--model", str(run), "--controllers", "ppo", "--episodes", "1", "--no-progress"]
    argv.append("--no-figures")
    sessions = yaml.safe_load((run / "provenance.yaml").read_text())
    for commit, dirty, said in (
        ("c" * 40, False, None),
        ("c" * 40, True, "commit cccccccc (with uncommitted changes); this evaluation runs"),
        ("a" * 40, False, "trained by commit aaaaaaaa; this evaluation runs commit cccccccc"),
    ):
        sessions[-1].update(git_commit=commit, git_dirty=dirty, project="0.1.0")
        (run / "provenance.yaml").write_text(yaml.safe_dump(sessions))
        call_main(capsys, evaluate.main, *argv)
        meta = json.loads((run / "eval" / "metrics.json").read_text())["meta"]
        notes = [n for n in meta["notes"] if n.startswith("The PPO run was trained by")]
        assert notes == ([] if said is None else [notes[0]]) and meta["code"] == {
            **now,
            "packages": {},
        }
        if said is not None:
            assert said in notes[0]
        report = (run / "eval" / "report.md").read_text()
        assert "- **code**: rail-suspension-rl, commit cccccccc\n" in report  # no packages


def test_an_interrupted_write_leaves_one_evaluation_whole(
    baselines, tmp_path, monkeypatch, ctrl_c_raises
):
    """Ctrl-C while the figures are drawn keeps the earlier evaluation's files; one while
    they move into place is held off until all have moved. Never a mix, no leftovers."""
    import os
    import signal

    import agents.evaluation as evaluation

    out = tmp_path / "eval"
    earlier = {p.name: p.read_bytes() for p in write_outputs(baselines, out)}
    later = dataclasses.replace(baselines, notes=["a later evaluation"])

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation, "plot_forces", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(later, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier  # no hidden folder
    monkeypatch.undo()

    replace, moved = os.replace, []

    def replace_then_ctrl_c(src, dst):
        replace(src, dst)
        if Path(dst).parent == out:  # a move into place, not a write of the staging folder
            moved.append(dst)
            if len(moved) == 1:
                os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C after the first file

    monkeypatch.setattr(evaluation.os, "replace", replace_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(later, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(earlier)
    assert len(moved) == len(earlier)
    assert "a later evaluation" in (out / "report.md").read_text()
    assert "a later evaluation" in (out / "metrics.json").read_text()


def test_two_evaluations_finishing_into_one_folder_do_not_mix(baselines, tmp_path):
    """An evaluation whose files are ready waits while another moves its own into the
    folder (before, the two sets of moves could interleave: one's report.md beside the
    other's metrics.json), then moves all of its own."""
    import threading
    import time

    from rail_env.files import folder_locked

    out = tmp_path / "eval"
    out.mkdir()
    later = dataclasses.replace(baselines, notes=["the second evaluation"])
    finished = threading.Event()
    with folder_locked(out):  # the first evaluation, mid-move
        (out / "report.md").write_text("the first evaluation's")
        second = threading.Thread(target=lambda: (write_outputs(later, out), finished.set()))
        second.start()
        deadline = time.monotonic() + 60  # until its files are drawn (report.md is last)
        while not (finished.is_set() or any(out.glob(".writing-*/report.md"))):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert not finished.wait(0.5)  # it waits for the folder
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["report.md"]
        assert (out / "report.md").read_text() == "the first evaluation's"
    second.join(60)
    assert finished.is_set()
    assert "the second evaluation" in (out / "report.md").read_text()
    listed = json.loads((out / "metrics.json").read_text())["meta"]["files"]
    assert sorted(p.name for p in out.iterdir()) == sorted(listed)  # no staging left


def test_a_new_evaluation_removes_the_last_one_s_files_it_does_not_write(baselines, tmp_path):
    """A profile's figure from an earlier evaluation used to stay beside a report that no
    longer linked it. Only what the earlier metrics.json lists goes; nothing else. (No
    figures drawn: a file of an earlier evaluation stands for them.)"""
    out = tmp_path / "eval"
    written = {p.name for p in write_outputs(baselines, out, figures=False)}
    record = json.loads((out / "metrics.json").read_text())
    assert set(record["meta"]["files"]) == written and "report.md" in written
    (out / "profile_old_track.png").write_bytes(b"an earlier evaluation's figure")
    (out / "mine.txt").write_text("the user's")  # listed by no evaluation
    (tmp_path / "outside.txt").write_text("not in the folder")
    record["meta"]["files"] += ["profile_old_track.png", "../outside.txt", "mine.txt/.."]
    (out / "metrics.json").write_text(json.dumps(record))
    write_outputs(baselines, out, figures=False)
    assert {p.name for p in out.iterdir()} == written | {"mine.txt"}
    assert (tmp_path / "outside.txt").read_text() == "not in the folder"
    (out / "metrics.json").write_text("{damaged")  # an unreadable list removes nothing
    (out / "profile_old_track.png").write_bytes(b"kept")
    write_outputs(baselines, out, figures=False)
    assert (out / "profile_old_track.png").read_bytes() == b"kept"


def test_same_seed_same_table():
    import gymnasium as gym

    def table():
        kw = {"placement": "both"}
        policy = make_controller("pid", gym.make("QuarterBogie-v0", **kw))
        return run_evaluation({"pid": (policy, kw)}, "both", episodes=2, progress=False).rows()

    assert table() == table()


@pytest.mark.parametrize("profile_start", [0.0, 120.0, "random"])
def test_a_measured_profile_is_run_whole_and_weighted_as_iso_says(tmp_path, profile_start):
    """A 1 mm sine at 4 Hz (5 m waves at 20 m/s), 1200 m from chainage 8000 m and 3 mm up:
    the run covers it all, and the passive a_w is the steady state's, from the reference
    A matrix's frequency response and ISO 2631-1's table (Wk(4 Hz) = 0.967). From its
    first sample also for a policy's env whose episodes start elsewhere along profiles
    (a run trained on one)."""
    import gymnasium as gym
    from conftest import reference_matrices

    speed, frequency, amplitude = 20.0, 4.0, 1e-3
    x = np.arange(0.0, 1200.0 + 1e-9, 0.05)
    path = tmp_path / "sine_section.csv"
    z = 0.003 + amplitude * np.sin(2 * np.pi * frequency * x / speed)
    np.savetxt(path, np.c_[8000.0 + x, z], delimiter=",", header="distance,level", comments="")
    kw = {"placement": "secondary", "profile_start": profile_start}
    policy = make_controller("passive", gym.make("QuarterBogie-v0", **kw))
    result = run_evaluation(
        {"passive": (policy, kw)},
        "secondary",
        episodes=1,
        progress=False,
        profiles=[(path, speed), (path, 40.0)],
    )
    names = [s.name for s in result.scenarios]
    assert names[-2:] == ["profile:sine_section@20", "profile:sine_section@40"]
    # a 5-m wave alone: the report says it is like no random track
    assert "m is like none of the spectra (the nearest" in result.scenarios[-1].description
    for name, v in (("profile:sine_section@20", 20.0), ("profile:sine_section@40", 40.0)):
        ep = result.episodes["passive"][name]
        assert ep.n == 1 and ep.time[-1, 0] == pytest.approx(1200.0 / v)
        expected = 0.003 + amplitude * np.sin(2 * np.pi * frequency * ep.time[:, 0] * v / speed)
        np.testing.assert_allclose(ep.track[:, 0], expected, rtol=0, atol=2e-9)
    a, b = reference_matrices()
    omega = 2 * np.pi * frequency
    coach = omega**2 * abs(np.linalg.solve(1j * omega * np.eye(6) - a, b)[0]) * amplitude
    a_w = result.metrics["passive"]["profile:sine_section@20"]["weighted_rms_accel"][0]
    assert a_w == pytest.approx(0.967 * coach / np.sqrt(2), rel=0.01)


def test_bad_profile_and_episode_arguments(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("distance,level\n0,0\n1,oops\n")
    good = tmp_path / "good.csv"
    good.write_text("distance,level\n0,0\n100,0.001\n")
    for args, message in (
        (["--profile", str(bad)], "bad.csv:3: expected numbers"),
        (["--profile", str(tmp_path / "none.csv")], "cannot open profile file"),
        # "speed must be > 0, got -5.0", naming no flag, before
        (["--profile", str(good), "--profile-speed", "-5"], "--profile-speed must be a speed > 0"),
        (["--profile", str(good), "--profile-speed", "nan"], "--profile-speed must be a speed > 0"),
        (["--profile-speed", "20"], "--profile-speed needs a --profile"),
        (["--episodes", "100000"], "--episodes must be at most 1000, got 100000"),
        # 100 m at 1 mm/s: 100,000 s per controller, each kept whole (it ran on for hours;
        # 1e-9 m/s failed in the env's check of a random track's size, with a traceback)
        (["--profile", str(good), "--profile-speed", "0.001"], "more than the 3,600 s allowed"),
        (["--profile", str(good), "--profile-speed", "1e-9"], "(at least 0.028 m/s)"),
        # km/h for m/s: a traceback after the other scenarios had run
        (
            ["--profile", str(good), "--profile-speed", "300"],
            "--profile-speed 300: speed is in m/s",
        ),
    ):
        argv = ["--placement", "secondary", "--controllers", "passive", *args]
        res = call_main(capsys, evaluate.main, *argv)
        assert res.returncode == 2 and message in res.stderr, (args, res.stderr)
        assert "usage:" in res.stderr


def test_random_tracks_of_a_chosen_spectrum_and_speed(capsys, tmp_path):
    """--random-track fra6@50 --random-track german-high@40: the random episodes run, in
    turn, on the env's own tracks of those cases and seeds (as a plain env reset with them
    gives), and the report and metrics.json say so; bad cases are usage errors."""
    import gymnasium as gym

    import rail_env  # noqa: F401

    argv = ["--placement", "secondary", "--controllers", "passive,pid", "--episodes", "3"]
    cases = ["--random-track", "fra6@50", "--random-track", "German-High @ 40"]
    out = tmp_path / "eval"
    res = call_main(
        capsys, evaluate.main, *argv, *cases, "--out", str(out), "--no-figures", "--no-progress"
    )
    assert res.returncode == 0, res.stderr
    meta = json.loads((out / "metrics.json").read_text())["meta"]
    described = "(spectrum @ speed): fra6 @ 50 m/s, german-high @ 40 m/s; held-out seeds"
    assert meta["scenarios"]["random"].endswith(described)
    text = (out / "report.md").read_text()
    assert described in text
    # The report's table by line: the PID's a_w on each line is that of plain runs of
    # the env's own tracks of the line and those seeds (episodes 0 and 2 on fra6 @ 50)
    from agents.rollout import run_episodes

    by_line = text[text.index("By line: mean a_w") :]
    row = re.search(r"\| pid \| ([0-9.]+) \| ([0-9.]+) \|", by_line)
    assert (
        row is not None and "| controller | fra6 @ 50 m/s (2) | german-high @ 40 m/s (1) |" in text
    )
    pid = make_controller("pid", gym.make("QuarterBogie-v0"))
    seeds = eval_seeds(3, 2000)
    for cell, (spectrum, speed), taken in (
        (row[1], ("fra6", 50.0), [0, 2]),
        (row[2], ("german-high", 40.0), [1]),
    ):
        kw = {"track": "random", "spectrum": spectrum, "speed": speed}
        plain = run_episodes(pid, kw, [seeds[i] for i in taken]).weighted_rms_accel().mean()
        assert float(cell) == pytest.approx(plain, rel=5e-4)
        kept = meta["a_w_by_line"]["random"]["pid"]  # metrics.json has them in full
        assert kept[f"{spectrum}@{speed:g}"] == pytest.approx(plain, rel=1e-12)
    assert re.search(r"\| passive \| [0-9.]+ \(-[0-9.]+ %\) \|", by_line)  # worse than the PID
    result = run_evaluation(
        {"passive": (make_controller("passive", gym.make("QuarterBogie-v0")), {})},
        "secondary",
        episodes=3,
        progress=False,
        random_cases=[("fra6", 50.0), ("german-high", 40.0)],
    )
    ep = result.episodes["passive"]["random"]
    for i, (spectrum, speed) in enumerate([("fra6", 50.0), ("german-high", 40.0), ("fra6", 50.0)]):
        env = gym.make("QuarterBogie-v0", track="random", spectrum=spectrum, speed=speed)
        env.reset(seed=eval_seeds(3, 2000)[i])
        levels = [env.step(np.zeros(1, np.float32))[4]["track"] for _ in range(ep.track.shape[0])]
        np.testing.assert_allclose(ep.track[:, i], levels, rtol=0, atol=1e-15)
    for case, message in (
        ("fra9@30", "unknown spectrum 'fra9'; valid spectra: ['fra1',"),
        ("fra4", "a random track is SPECTRUM@SPEED, the speed in m/s and > 0 (fra6@50)"),
        ("fra4@-30", "a random track is SPECTRUM@SPEED"),
        ("fra4@300", "speed is in m/s, at most 160 (576 km/h"),  # km/h for m/s
        (
            "fra4@108 km/h",
            "a random track's speed is in m/s, got 'fra4@108 km/h': 108 km/h is fra4@30",
        ),
    ):
        res = call_main(capsys, evaluate.main, *argv, "--random-track", case)
        assert res.returncode == 2 and f"--random-track {case}: {message}" in res.stderr
        assert "usage:" in res.stderr and "Traceback" not in res.stderr
    with pytest.warns(UserWarning, match="speed 150 m/s is 540 km/h, above any ICF"):
        check_random_case("fra4", 150.0, {"episode_seconds": 2e4})  # within the size limit
        with pytest.raises(ValueError, match="more than the 50,000,000"):  # longer ones
            check_random_case("fra4", 150.0, {"episode_seconds": 3e4})


def test_a_warning_is_said_once_and_noted_once(capsys, tmp_path):
    """A speed likely meant in km/h reaches every controller's env and every episode: it
    is one ``evaluate.py: warning:`` line on stderr (it was one traceback-like pair of
    lines per env, naming dataclasses.py), and one note in the report."""
    out = tmp_path / "eval"
    argv = ["--placement", "secondary", "--controllers", "passive,pid,lqg", "--episodes", "2"]
    res = call_main(
        capsys,
        evaluate.main,
        *argv,
        "--random-track",
        "fra4@75",
        "--out",
        str(out),
        "--no-figures",
        "--no-progress",
    )
    assert res.returncode == 0, res.stderr
    said = "speed 75 m/s is 270 km/h, above any ICF coach's 160 km/h"
    assert res.stderr.count(said) == 1 and f"evaluate.py: warning: {said}" in res.stderr
    assert "dataclasses.py" not in res.stderr and "UserWarning" not in res.stderr
    assert (out / "report.md").read_text().count(said) == 1


def test_a_profile_too_short_for_one_step_fails_before_any_run(tmp_path):
    class MustNotRun:
        def predict(self, *args, **kwargs):
            raise AssertionError("an episode ran before the settings were checked")

    short = tmp_path / "short.csv"
    short.write_text("distance,level\n0,0\n0.1,0.001\n")  # 3 ms at 30 m/s
    policies = {"passive": (MustNotRun(), {"placement": "secondary"})}
    with pytest.raises(ValueError, match=r"episode_seconds \(0.00333.*at least one dt"):
        run_evaluation(policies, "secondary", 1, progress=False, profiles=[(short, 30.0)])
    same = tmp_path / "other" / "short.csv"
    same.parent.mkdir()
    same.write_text(short.read_text())
    with pytest.raises(ValueError, match="different names"):
        run_evaluation(
            policies, "secondary", 1, progress=False, profiles=[(short, 30.0), (same, 30.0)]
        )


def tiny_secondary_run(tmp_path, *args, name="run"):
    """A secondary run of 256 steps in 1-s episodes, with train.py's extra ``args``, in
    ``tmp_path / name``."""
    config = tmp_path / "tiny.yml"
    config.write_text(
        "default: {n_steps: 64, batch_size: 64, n_epochs: 1, policy_kwargs: {net_arch: [8]},"
        " env: {episode_seconds: 1.0}}\n"
    )
    tiny = ["--timesteps", "256", "--n-envs", "4", "--eval-episodes", "1", "--evaluations", "1"]
    return train.main(
        [
            *("--placement", "secondary", *args, "--out", str(tmp_path / name)),
            *("--config", str(config), *tiny, "--no-progress"),
        ]
    )


def test_a_default_folder_keeps_another_evaluation(tmp_path, capsys):
    """<run>/eval holds one evaluation; another (other tracks, episodes) goes to eval-2,
    eval-3, ... and the same one run again replaces its own folder. --out is the user's:
    replaced."""
    run = tiny_secondary_run(tmp_path)
    base = ["--model", str(run), "--controllers", "ppo,pid", "--no-progress", "--no-figures"]

    def evaluated(*extra):
        out = evaluate.main([*base, *extra])
        return out, json.loads((out / "metrics.json").read_text())

    first, default = evaluated("--episodes", "1")
    assert first == run / "eval"
    assert evaluated("--episodes", "1") == (first, default)  # the same: its own folder
    line, on_fra6 = evaluated("--episodes", "1", "--random-track", "fra6@50")
    assert line == run / "eval-2" and "holds another evaluation (its scenarios differ)" in (
        capsys.readouterr().err
    )
    assert json.loads((first / "metrics.json").read_text()) == default  # kept
    assert evaluated("--episodes", "2")[0] == run / "eval-3"
    assert evaluated("--episodes", "1", "--random-track", "fra6@50") == (line, on_fra6)
    mine = tmp_path / "mine"
    capsys.readouterr()
    assert evaluated("--episodes", "1", "--out", str(mine))[0] == mine
    assert evaluated("--episodes", "1", "--out", str(mine))[0] == mine  # the same again
    assert "holds another evaluation" not in capsys.readouterr().err
    assert evaluated("--episodes", "2", "--out", str(mine))[0] == mine  # replaced, and said
    err = capsys.readouterr().err
    assert (
        f"note: {mine} holds another evaluation (its episodes per scenario and scenarios "
        "differ); this one replaces it"
    ) in err


def test_no_figures_writes_the_same_tables_and_report_without_the_figures(baselines, tmp_path):
    """--no-figures: the same metrics and report, less its figures and their captions;
    run into a folder of the same evaluation with figures, it removes them (the folder
    holds one evaluation's files, as metrics.json lists them)."""
    argv = ["--placement", "secondary", "--controllers", "passive,pid", "--episodes", "1"]
    out = tmp_path / "eval"
    evaluate.main([*argv, "--out", str(out), "--no-progress"])
    drawn = json.loads((out / "metrics.json").read_text())
    report = (out / "report.md").read_text()
    assert {p.name for p in out.glob("*.png")} >= {"step_displacement.png", "comfort_bars.png"}
    evaluate.main([*argv, "--out", str(out), "--no-progress", "--no-figures"])
    assert sorted(p.name for p in out.iterdir()) == ["metrics.csv", "metrics.json", "report.md"]
    plain = json.loads((out / "metrics.json").read_text())
    assert plain["rows"] == drawn["rows"]
    assert plain["meta"]["files"] == ["metrics.json", "metrics.csv", "report.md"]
    without = (out / "report.md").read_text()
    assert "![" not in without and "](step_displacement.png)" in report
    figures = re.findall(r"!\[\w+\]\(\w+\.png\)\n\n[^\n]+\n\n?", report)
    assert len(figures) == len(drawn["meta"]["files"]) - 3 == 8  # each figure, captioned
    stripped = functools.reduce(lambda text, fig: text.replace(fig, ""), figures, report)
    assert stripped.rstrip("\n") == without.rstrip("\n")  # the rest, word for word


def test_a_profile_ppo_trained_on_is_flagged_as_not_held_out(tmp_path, capsys):
    x = np.arange(0.0, 60.5, 0.5)  # 60 m: 2 s at 30 m/s
    section = tmp_path / "section.csv"
    np.savetxt(section, np.c_[x, 0.002 * np.sin(x / 3)], delimiter=",", header="distance,level")
    section.write_text(section.read_text().removeprefix("# "))
    other = tmp_path / "other.csv"
    other.write_text(section.read_text())
    run = tiny_secondary_run(tmp_path, "--track", str(section))
    beside = tiny_secondary_run(tmp_path, "--track", str(other), name="beside")
    profiles = ["--profile", str(section), "--profile", str(other)]
    out = evaluate.main(
        [
            *("--placement", "secondary", "--model", str(run), "--controllers", "ppo,passive"),
            *("--episodes", "1", *profiles, "--out", str(tmp_path / "eval"), "--no-progress"),
            *("--no-figures", "--also", str(beside)),
        ]
    )
    report = (out / "report.md").read_text()
    assert f"PPO trained on {section}: its rows on that profile are on its training" in report
    assert "PPO trained on " + str(other) not in report
    # an --also run's rows too (a second PPO run's rows: ppo-2)
    assert f"PPO (ppo-2) trained on {other}: its rows on that profile are on its" in report
    assert "PPO (ppo-2) trained on " + str(section) not in report
    # The training profile moved away: the policy still evaluates on the held-out tracks,
    # and only a resumed training, which needs it, refuses.
    section.unlink()
    out = evaluate.main(
        [
            *("--model", str(run), "--controllers", "ppo", "--episodes", "1", "--no-progress"),
            "--no-figures",
        ]
    )
    assert "ppo" in json.loads((out / "metrics.json").read_text())["meta"]["env"]
    res = call_main(capsys, train.main, "--resume", str(run), "--timesteps", "512")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert f"--resume {run}: track profile file '{section}' does not exist" in res.stderr


def test_a_profile_too_short_for_the_preview_is_noted_in_the_report(tmp_path):
    """A run over a whole measured profile: its preview reads past the profile's end for
    the last preview_seconds. The report says so (it was on stderr only)."""
    x = np.arange(0.0, 60.5, 0.5)  # 60 m: 2 s at 30 m/s
    section = tmp_path / "section.csv"
    section.write_text("distance,level\n" + "".join(f"{a},{0.002 * np.sin(a / 3)}\n" for a in x))
    run = tiny_secondary_run(tmp_path, "--preview", "0.2")
    out = evaluate.main(
        [
            *("--model", str(run), "--controllers", "ppo,pid", "--episodes", "1"),
            *("--profile", str(section), "--out", str(tmp_path / "eval"), "--no-progress"),
            "--no-figures",
        ]
    )
    report = (out / "report.md").read_text()
    assert "for the last 0.20 s of each episode the preview reads the profile's last" in report
    assert report.count("preview reads the profile's last level") == 1  # once, not per env


def test_randomized_bogies_are_the_same_for_every_controller(tmp_path):
    out = evaluate.main(
        [
            *("--placement", "secondary", "--controllers", "passive,pid", "--episodes", "2"),
            *("--randomize-params", "--out", str(tmp_path / "eval"), "--no-progress"),
            "--no-figures",
        ]
    )
    report = (out / "report.md").read_text()
    assert "Bogie parameters drawn per episode" in report
    assert "over 5 episodes (nominal 8,000 kg)" in report  # a step, 2 bumps, 2 random
    import gymnasium as gym

    kw = {"placement": "secondary", "randomize_params": True}
    policies = {
        name: (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
        for name in ("passive", "pid")
    }
    drawn = run_evaluation(policies, "secondary", episodes=2, progress=False)
    nominal = run_evaluation(
        {"passive": (policies["passive"][0], {"placement": "secondary"})},
        "secondary",
        episodes=2,
        progress=False,
    )
    for scenario in ("step", "bump", "random"):
        passive, pid = (drawn.episodes[c][scenario] for c in ("passive", "pid"))
        assert passive.params == pid.params and len(passive.params) == passive.n
        masses = [p["coach_mass"] for p in passive.params]
        assert all(6800.0 <= m <= 9200.0 for m in masses)  # the paper's 8 t, tare to laden
        assert masses != [p["coach_mass"] for p in nominal.episodes["passive"][scenario].params]
        a_w = drawn.metrics["passive"][scenario]["weighted_rms_accel"]
        assert not np.allclose(a_w, nominal.metrics["passive"][scenario]["weighted_rms_accel"])


def test_a_run_trained_on_drawn_bogies_is_evaluated_on_them_and_the_report_says_so(tmp_path):
    """A run trained with randomize_params: its env, so every controller runs on drawn
    bogies without --randomize-params. The report says so, and that PPO trained on
    them, and gives the masses drawn (it said neither before)."""
    config = tmp_path / "drawn.yml"
    config.write_text(
        "default: {n_steps: 64, batch_size: 64, n_epochs: 1, policy_kwargs: {net_arch: [8]},"
        " env: {episode_seconds: 1.0, randomize_params: true}}\n"
    )
    run = train.main(
        [
            *("--placement", "secondary", "--config", str(config), "--timesteps", "64"),
            *("--n-envs", "1", "--eval-episodes", "1", "--evaluations", "1"),
            *("--out", str(tmp_path / "run"), "--no-progress"),
        ]
    )
    out = evaluate.main(
        [
            *("--model", str(run), "--controllers", "passive,ppo", "--episodes", "2"),
            *("--out", str(tmp_path / "eval"), "--no-progress", "--no-figures"),
        ]
    )
    report = (out / "report.md").read_text()
    assert "Bogie parameters drawn per episode" in report
    assert "the same for every controller; PPO trained on bogies drawn so" in report
    assert "over 5 episodes (nominal 8,000 kg)" in report
    plain = evaluate.main(  # on the nominal bogie the report says neither
        [
            *("--placement", "secondary", "--controllers", "passive", "--episodes", "1"),
            *("--out", str(tmp_path / "nominal"), "--no-progress", "--no-figures"),
        ]
    )
    assert "Bogie parameters drawn" not in (plain / "report.md").read_text()


def test_sensor_noise_reaches_every_controller_and_the_report(tmp_path):
    """`--sensor-noise`: the passive bogie does not read its sensors, so its rows are those
    without noise; the PID acts on noisy readings and so changes; the report says so."""
    rows = {}
    for noise in ("0", "0.1"):
        out = evaluate.main(
            [
                *("--placement", "secondary", "--controllers", "passive,pid", "--episodes", "2"),
                *("--sensor-noise", noise, "--out", str(tmp_path / noise), "--no-progress"),
                "--no-figures",
            ]
        )
        rows[noise] = json.loads((out / "metrics.json").read_text())
        report = (out / "report.md").read_text()
        assert ("Sensor noise: RMS 0.1 of each measured entry's scale" in report) == (noise != "0")
        assert ("Gains of pid tuned without sensor noise" in report) == (noise != "0")  # shipped

    def a_w(noise, controller):
        (row,) = [
            r
            for r in rows[noise]["rows"]
            if (r["controller"], r["scenario"], r["metric"])
            == (controller, "random", "weighted_rms_accel")
        ]
        return row["mean"]

    assert a_w("0.1", "passive") == a_w("0", "passive")
    assert a_w("0.1", "pid") != a_w("0", "pid")
    # gains tuned with the noise (a --gains-dir's): the report says which
    record = json.loads((ROOT / "agents" / "gains" / "pid-secondary-ideal.json").read_text())
    record["env"]["sensor_noise"] = 0.1
    (tmp_path / "gains").mkdir()
    (tmp_path / "gains" / "pid-secondary-ideal.json").write_text(json.dumps(record))
    out = evaluate.main(
        [
            *("--placement", "secondary", "--controllers", "pid,skyhook", "--episodes", "1"),
            *("--sensor-noise", "0.1", "--gains-dir", str(tmp_path / "gains")),
            *("--out", str(tmp_path / "own"), "--no-progress", "--no-figures"),
        ]
    )
    report = (out / "report.md").read_text()
    assert "Gains of pid tuned with sensor_noise=0.1, skyhook tuned without sensor noise" in report


def test_damaged_tuned_gains_are_a_usage_error(tmp_path, monkeypatch, capsys):
    import shutil

    import agents.base

    shutil.copytree(ROOT / "agents" / "gains", tmp_path / "gains")
    (tmp_path / "gains" / "pid-secondary-ideal.json").write_text("{")  # a hand edit gone wrong
    monkeypatch.setattr(agents.base.resources, "files", lambda _: tmp_path)
    res = call_main(capsys, evaluate.main, "--placement", "secondary", "--controllers", "pid")
    assert res.returncode == 2
    assert "evaluate.py: error: pid: " in res.stderr and "not readable tuned gains" in res.stderr


def test_a_zero_noise_flag_is_the_evaluation_without_it(tmp_path, capsys):
    """--sensor-noise 0 is the env's default: it was recorded as another env, so the
    same evaluation again was said to differ (and a default folder moved it to eval-2)."""
    import json

    out = tmp_path / "eval"
    argv = ["--placement", "secondary", "--controllers", "passive", "--episodes", "1"]
    argv += ["--no-figures", "--no-progress", "--out", str(out)]
    assert call_main(capsys, evaluate.main, *argv).returncode == 0
    first = json.loads((out / "metrics.json").read_text())["meta"]["env"]
    res = call_main(capsys, evaluate.main, *argv, "--sensor-noise", "0")
    assert res.returncode == 0 and "holds another evaluation" not in res.stderr
    assert json.loads((out / "metrics.json").read_text())["meta"]["env"] == first
    assert "sensor_noise" not in json.dumps(first)


def test_a_gains_dir_s_value_that_is_not_a_gain_is_a_usage_error_naming_the_file(tmp_path, capsys):
    """``"secondary": null`` in a --gains-dir's skyhook file was a TypeError traceback."""
    import json

    record = json.loads((ROOT / "agents" / "gains" / "skyhook-secondary-ideal.json").read_text())
    path = tmp_path / "skyhook-secondary-ideal.json"
    path.write_text(json.dumps({**record, "gains": {"secondary": None}}))
    res = call_main(
        capsys,
        evaluate.main,
        *("--placement", "secondary", "--controllers", "skyhook", "--gains-dir", str(tmp_path)),
    )
    assert res.returncode == 2
    assert (
        f"evaluate.py: error: skyhook: {path}: the skyhook gain of loop 'secondary' must be a "
        "finite number >= 0 N s/m, got None"
    ) in res.stderr


@pytest.mark.parametrize(("key", "value"), [("spectrum", "fra9"), ("episode_seconds", "ten")])
def test_an_edited_env_record_of_tuned_gains_leaves_their_tracks_unknown(tmp_path, key, value):
    """A --gains-dir file whose env record was edited past reading (an unknown spectrum,
    a length in words): train.py's PID reference and evaluate.py's notes take its
    tracks as unknown, as a file written by hand, where train.py ended in a traceback."""
    gains = tmp_path / "gains"
    gains.mkdir()
    record = json.loads((ROOT / "agents" / "gains" / "pid-secondary-ideal.json").read_text())
    record["env"][key] = value
    (gains / "pid-secondary-ideal.json").write_text(json.dumps(record))
    tiny = ["--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1", "--evaluations", "1"]
    run = train.main(
        ["--placement", "secondary", "--gains-dir", str(gains), "--out", str(tmp_path / "r"),
         *tiny, "--no-progress"]
    )  # fmt: skip
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    assert reference["tuned_on_other_tracks"] is None
    out = evaluate.main(
        ["--model", str(run), "--controllers", "pid,ppo", "--episodes", "1", "--no-figures",
         "--no-progress", "--out", str(tmp_path / "e")]
    )  # fmt: skip
    assert "not the same tracks" not in (out / "report.md").read_text()


def test_gains_tuned_on_other_tracks_than_the_run_s_are_said_and_the_fix_runs(
    tmp_path, capsys, monkeypatch
):
    """A run trained on German-high at 40 m/s against the shipped PID and skyhook, tuned
    on FRA 4 at 30 m/s: the report, the headline and train.py's PID line say so, with
    the tuning command. That command, run (at a tiny budget), gives gains the report
    then takes as tuned on the run's tracks, as does the evaluation the note then gives
    (the folders' names have spaces: the commands quote them)."""
    import shlex

    from agents import tune

    monkeypatch.chdir(tmp_path)  # tune's study database: runs/tune/ here
    run = tmp_path / "the run"
    train.main(
        [
            *("--placement", "secondary", "--spectrum", "german-high", "--speed", "40"),
            *("--timesteps", "1", "--n-envs", "1", "--eval-episodes", "1"),
            *("--evaluations", "1", "--out", str(run), "--no-progress"),
        ]
    )
    out, err = capsys.readouterr()
    assert "the PID tuned on other tracks (random tracks, fra4 at 30 m/s)" in out
    assert "and PPO trained on random tracks, german-high at 40 m/s" in err
    common = ["--model", str(run), "--controllers", "passive,pid,skyhook,ppo", "--episodes", "1"]
    common.append("--no-figures")
    folder = evaluate.main([*common, "--out", str(tmp_path / "shipped"), "--no-progress"])
    out, err = capsys.readouterr()
    report = (folder / "report.md").read_text()
    note = report[report.index("The gains of pid") :].split("\n")[0]
    shipped = ROOT / "agents" / "gains"
    assert f"pid ({shipped / 'pid-secondary-ideal.json'}) and skyhook (" in note
    assert "were tuned on random tracks, fra4 at 30 m/s, and PPO trained on random " in note
    assert "the PID (tuned on other tracks)'s" in out  # the headline
    commands = note[note.index("python -m agents.tune") : note.index(", then evaluate.py")]
    then = note[note.index(", then evaluate.py") + len(", then ") :].split(":")[0]
    gains = tmp_path / "my gains"
    for command in commands.split(" and "):
        words = shlex.split(command.replace("DIR", shlex.quote(str(gains))))
        assert words[:3] == ["python", "-m", "agents.tune"]
        tiny = ["--trials", "1", "--episodes", "1", "--polish", "0", "--no-progress"]
        tune.main([*words[3:], *tiny])
    tuned = json.loads((gains / "pid-secondary-ideal.json").read_text())["env"]
    assert (tuned["track"], tuned["spectrum"], tuned["speed"]) == ("random", "german-high", 40.0)
    capsys.readouterr()
    words = shlex.split(then.replace("DIR", shlex.quote(str(gains))))
    assert words[:3] == ["evaluate.py", "--model", str(run)]
    folder = evaluate.main([*words[1:], *common[2:], "--out", str(tmp_path / "own")])
    out, err = capsys.readouterr()
    assert "not the same tracks" not in (folder / "report.md").read_text() + err
    assert "the tuned PID's" in out
    # the run's env without PPO itself: no comparison with PPO, so no note
    alone = ["--model", str(run), "--controllers", "pid", "--episodes", "1", "--no-figures"]
    alone.append("--no-progress")
    folder = evaluate.main([*alone, "--out", str(tmp_path / "pid-alone")])
    assert "not the same tracks" not in (folder / "report.md").read_text()


def test_gains_tuned_for_the_run_s_bogie_replace_the_shipped_ones(tmp_path, capsys, monkeypatch):
    """A run on a heavier coach: the shipped PID was tuned for the nominal one, and the
    report says so. ``--gains-dir`` with gains tuned on the run's env takes their place
    (here a PID of negligible gains, whose rows must then be the passive bogie's), and
    the warning goes."""
    config = tmp_path / "heavy.yml"
    config.write_text("default:\n  env: {params: {coach_mass: 12000.0}}\n")
    run = tmp_path / "run"
    train.main(
        [
            *("--placement", "secondary", "--config", str(config), "--timesteps", "1"),
            *("--n-envs", "1", "--eval-episodes", "1", "--evaluations", "1"),
            *("--out", str(run), "--no-progress"),
        ]
    )
    out, err = capsys.readouterr()  # the training's PID reference line says so too
    heavier = "params.coach_mass 12000 here, 8000 tuned"
    assert f"the pid gains of {ROOT / 'agents' / 'gains' / 'pid-secondary-ideal.json'}" in err
    assert f"the PID tuned for another env ({heavier})" in out
    reference = json.loads((run / "validation_reference.json").read_text())
    assert reference["pid"]["tuned_elsewhere"] == [heavier]
    common = ["--model", str(run), "--controllers", "passive,pid", "--episodes", "1"]
    common.append("--no-figures")

    def evaluated(*extra):
        out = evaluate.main([*common, *extra, "--no-progress"])
        rows = json.loads((out / "metrics.json").read_text())["rows"]
        a_w = {
            r["controller"]: r["mean"]
            for r in rows
            if (r["scenario"], r["metric"]) == ("random", "weighted_rms_accel")
        }
        return (out / "report.md").read_text(), a_w

    report, a_w = evaluated("--out", str(tmp_path / "shipped"))
    assert "tuned for another env (params.coach_mass 12000 here, 8000 tuned)" in report
    assert "not the same tracks" not in report  # trained on the shipped gains' tracks
    assert a_w["pid"] < 0.9 * a_w["passive"]  # the shipped gains do act

    gains = tmp_path / "gains"
    gains.mkdir()
    record = {
        "controller": "pid",
        "placement": "secondary",
        "actuator": "ideal",
        "gains": {"secondary": {"kp": 1e-9, "ki": 1e-9, "kd": 1e-9}},  # next to no force
        "env": {"params": {"coach_mass": 12000.0}},
    }
    (gains / "pid-secondary-ideal.json").write_text(json.dumps(record))
    report, a_w = evaluated("--gains-dir", str(gains), "--out", str(tmp_path / "own"))
    assert "tuned for another env" not in report
    assert f"pid: gains of {gains / 'pid-secondary-ideal.json'} (--gains-dir)" in report
    assert a_w["pid"] == pytest.approx(a_w["passive"], rel=1e-6)
    # train.py takes them for its PID reference line, and keeps where they came from.
    capsys.readouterr()
    again = tmp_path / "run-with-own-gains"
    train.main(
        [
            *("--placement", "secondary", "--config", str(config), "--timesteps", "1"),
            *("--n-envs", "1", "--eval-episodes", "1", "--evaluations", "1"),
            *("--out", str(again), "--gains-dir", str(gains), "--no-progress"),
        ]
    )
    out, err = capsys.readouterr()
    assert "the tuned PID " in out and "tuned for another env" not in out + err
    reference = json.loads((again / "validation_reference.json").read_text())["pid"]
    assert reference["gains"] == record["gains"] and reference["tuned_elsewhere"] == []
    kept = yaml.safe_load((again / "config.yaml").read_text())["validation"]
    assert kept["pid_gains_dir"] == str(gains.resolve())
    monkeypatch.chdir(tmp_path)  # no --out and no PPO: runs/eval-<placement> here, not the repo's
    out = evaluate.main([*common[2:], "--model", str(again), "--no-progress"])  # its own
    assert out.resolve() == (tmp_path / "runs" / "eval-secondary").resolve()
    own = f"{gains.resolve() / 'pid-secondary-ideal.json'} (the run's train.py --gains-dir)"
    assert f"pid: gains of {own}, not the shipped ones" in (out / "report.md").read_text()
    moved = gains.rename(tmp_path / "moved")  # the run's folder gone: said, shipped ones run
    out = evaluate.main([*common[2:], "--model", str(again), "--no-progress"])
    assert (
        f"trained with --gains-dir {gains.resolve()}, which is gone"
        in (out / "report.md").read_text()
    )
    gains = moved.rename(gains)

    record["controller"] = "skyhook"  # a file copied in under another name
    (gains / "pid-secondary-ideal.json").write_text(json.dumps(record))
    res = call_main(capsys, evaluate.main, *common, "--gains-dir", str(gains), "--no-progress")
    assert res.returncode == 2 and "holds the gains of {'controller': 'skyhook'}" in res.stderr
    (gains / "pid-secondary-ideal.json").rename(gains / "pid-primary-ideal.json")
    res = call_main(capsys, evaluate.main, *common, "--gains-dir", str(gains), "--no-progress")
    assert res.returncode == 0
    assert f"--gains-dir {gains} holds none of pid-secondary-ideal.json;" in res.stderr
    res = call_main(capsys, evaluate.main, *common, "--gains-dir", str(tmp_path / "none"))
    assert res.returncode == 2 and "--gains-dir" in res.stderr and "is not a folder" in res.stderr
    # the shipped gains' own folder is the shipped gains: no note of a folder of one's own
    # and no warning of gains tuned before the tuner polished (the shipped ones were kept)
    shipped = ROOT / "agents" / "gains"
    res = call_main(capsys, evaluate.main, *common, "--gains-dir", str(shipped), "--no-progress")
    plain = call_main(capsys, evaluate.main, *common, "--no-progress")
    assert res.returncode == plain.returncode == 0
    assert res.stderr == plain.stderr and "not the shipped ones" not in res.stdout


def test_the_comfort_bars_start_at_zero_where_an_interval_reaches_below(monkeypatch, tmp_path):
    """Of 2 episodes the 95 % interval is the mean ± 12.7 standard errors (Student's t at
    1 degree of freedom), and for the passive bogie on the bumps it reaches below zero,
    where no comfort measure is: the bars' axes start at 0."""
    import gymnasium as gym
    from scipy import stats

    import rail_env  # noqa: F401
    from agents import evaluation

    kw = {"placement": "secondary", "observation": observation_for("passive")}
    policies = {"passive": (make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw)}
    result = run_evaluation(policies, "secondary", episodes=2, progress=False)
    a_w = result.metrics["passive"]["bump"]["weighted_rms_accel"]
    lower = a_w.mean() - stats.t.ppf(0.975, 1) * a_w.std(ddof=1) / np.sqrt(2)
    assert lower < 0  # what the axes would show
    figures = {}
    monkeypatch.setattr(evaluation, "_save", lambda fig, path: figures.setdefault("bars", fig))
    evaluation.plot_bars(result, tmp_path)
    assert [ax.get_ylim()[0] for ax in figures["bars"].axes] == [0.0, 0.0, 0.0]


def test_each_controller_keeps_its_colour_in_every_figure(monkeypatch, tmp_path):
    """On `both` (two actuators a controller): a controller's colour is the same in the
    bars and in every line figure, both its force lines share it, and no two
    controllers share a colour and a dash (curves that coincide stay apart)."""
    import gymnasium as gym
    from matplotlib.colors import to_hex

    import rail_env  # noqa: F401
    from agents import evaluation

    names = ("passive", "pid", "skyhook")
    policies = {}
    for name in names:
        kw = {"placement": "both", "observation": observation_for(name)}
        policies[name] = (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
    result = run_evaluation(policies, "both", episodes=1, progress=False)
    figures = {}

    def keep(fig, path):
        figures[Path(path).name] = fig
        return path

    monkeypatch.setattr(evaluation, "_save", keep)
    evaluation.plot_bars(result, tmp_path)
    evaluation.plot_comfort_power(result, tmp_path)
    evaluation.plot_forces(result, tmp_path)
    evaluation.plot_transmissibility(result, tmp_path)
    evaluation.plot_psd(result, tmp_path)
    evaluation.plot_step_responses(result, tmp_path)
    bars = figures["comfort_bars.png"].axes[0]
    colour = {}
    for container in bars.containers:
        if hasattr(container, "patches"):
            colour[container.get_label()] = to_hex(container.patches[0].get_facecolor())
    assert sorted(colour) == sorted(names) and len(set(colour.values())) == len(names)
    for ax in figures["force_history.png"].axes:
        lines = ax.get_lines()
        assert len(lines) == 2 * len(names)  # two actuators each, in the legend once
        for k, name in enumerate(names):
            assert {to_hex(line.get_color()) for line in lines[2 * k : 2 * k + 2]} == {colour[name]}
    # each controller's point at its mean power and a_w on the random tracks, its colour
    points = figures["comfort_power.png"].axes[0].containers  # one errorbar each
    active = [n for n in names if n != "passive"]  # passive draws nothing: left out
    assert [c.get_label() for c in points] == active
    for point, name in zip(points, active, strict=True):
        random, line = result.metrics[name]["random"], point.lines[0]
        xy = (random["actuator_power"].mean(), random["weighted_rms_accel"].mean())
        np.testing.assert_allclose([line.get_xdata()[0], line.get_ydata()[0]], xy)
        assert to_hex(line.get_color()) == colour[name]
    reference = figures["transmissibility.png"].axes[0].get_lines().pop()
    assert reference.get_label() == "the bogie without actuators, exact"
    a, b = reference_matrices()  # equations (1)-(3) written out in conftest
    f = reference.get_xdata()
    exact = [abs(np.linalg.solve(2j * np.pi * fk * np.eye(6) - a, b)[0]) for fk in f]
    np.testing.assert_allclose(reference.get_ydata(), exact, rtol=1e-9)
    for figure in ("transmissibility.png", "accel_psd.png", "step_acceleration.png"):
        lines = [line for line in figures[figure].axes[0].get_lines() if line is not reference]
        assert [line.get_label() for line in lines] == list(names)
        assert [to_hex(line.get_color()) for line in lines] == [colour[n] for n in names]
        assert len({line.get_linestyle() for line in lines}) == len(names), figure


def test_a_run_trained_on_another_line_is_pointed_to_its_own(tmp_path):
    run = tiny_secondary_run(tmp_path, "--spectrum", "german-high", "--speed", "40")
    base = ["--model", str(run), "--controllers", "ppo,pid", "--episodes", "1", "--no-figures"]
    base.append("--no-progress")
    note = (
        "PPO trained on random tracks of german-high at 40 m/s, which are not among the "
        "random tracks here: --random-track german-high@40 evaluates it on its own line"
    )
    out = evaluate.main([*base, "--out", str(tmp_path / "default")])
    assert note in (out / "report.md").read_text()
    own = ["--random-track", "german-high@40", "--out", str(tmp_path / "own")]
    out = evaluate.main([*base, *own])
    report = (out / "report.md").read_text()
    assert note not in report and "german-high @ 40 m/s; held-out seeds" in report


def test_the_report_names_the_weighting_its_a_w_is_taken_with(tmp_path):
    """An env with Sperling's weighting: its a_w is the RMS of the B-weighted coach
    acceleration, which Sperling's Wz is of (100 a_B)^(2/6.67); the report says so, not
    ISO 2631-1 Wk."""
    import gymnasium as gym

    kw = {"placement": "secondary", "weighting": "Sperling"}
    env = gym.make("QuarterBogie-v0", **kw)
    policies = {name: (make_controller(name, env), kw) for name in ("passive", "lqg")}
    result = run_evaluation(policies, "secondary", episodes=1, progress=False)
    ep = result.episodes["lqg"]["random"]
    a_b = ep.weighted_rms_accel()[0]
    assert ep.sperling()[0] == pytest.approx((100 * a_b) ** (2 / 6.67), rel=0.02)
    text = (tmp_path / "report.md").read_text() if write_outputs(result, tmp_path) else ""
    assert "Mean a_w (Sperling's B(f) weighted RMS coach acceleration)" in text
    assert "from the env's streaming weighting filter (Sperling's B(f))" in text
    assert "is the reduction of the weighted RMS coach acceleration (Sperling's B(f))" in text
    assert "ISO 2631-1 Wk" not in text  # the PSD's weighting too
    assert "weighted as its a_w is (Sperling's B(f))" in text


def test_the_report_says_which_line_lqg_is_designed_for():
    """LQG's model of the track is the env's spectrum at its speed: optimal there, run
    as it is on the random tracks of other lines (as PPO runs its policy there)."""
    import gymnasium as gym

    for kw, episodes, others in (
        ({"placement": "secondary"}, 1, None),
        ({"placement": "secondary", "spectrum": "german-high", "speed": 40.0}, 2, "fra4 @ 30"),
    ):
        env = gym.make("QuarterBogie-v0", **kw)
        policies = {"lqg": (make_controller("lqg", env), kw)}
        result = run_evaluation(policies, "secondary", episodes=episodes, progress=False)
        text = report(result, result.rows(), result.comparisons(), [])
        line = f"{env.unwrapped.config.track_options.spectrum} at {kw.get('speed', 30.0):g} m/s"
        assert f"(`agents.lqg`), designed for {line} (the env's line) and near-optimal" in text
        if others is None:  # evaluated on its own line only
            assert "it runs that design" not in text
        else:
            assert f"on the random tracks of {others} m/s, fra5 @ 40 m/s it runs that" in text


def test_a_full_disk_is_one_line_and_the_folder_keeps_the_earlier_evaluation(
    tmp_path, capsys, monkeypatch
):
    """ENOSPC while the figures are written (Pillow's PNG writer raises it while
    handling an error of its own): before, a traceback of three exceptions."""
    import errno

    import agents.evaluation as evaluation

    out = tmp_path / "eval"
    argv = ["--placement", "secondary", "--controllers", "passive", "--episodes", "1"]
    assert call_main(capsys, evaluate.main, *argv, "--out", str(out)).returncode == 0
    earlier = {p.name: p.read_bytes() for p in out.iterdir()}

    def disk_full(*args, **kwargs):
        try:
            raise AttributeError("'_idat' object has no attribute 'fileno'")
        except AttributeError:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)) from None

    monkeypatch.setattr(evaluation, "plot_forces", disk_full)
    res = call_main(capsys, evaluate.main, *argv, "--out", str(out), "--episodes", "2")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert (
        f"evaluate.py: error: cannot write {out}: No space left on device; nothing of this "
        f"evaluation was written to {out}; free some space, or give --out a folder on another "
        "disk, and evaluate again"
    ) in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier  # no staging folder


def test_a_default_folder_that_cannot_be_written_says_to_give_out(tmp_path, capsys, monkeypatch):
    """Beside a run on a read-only disk the default folder cannot be made: the error
    says what to do, before any episode runs."""
    import rail_env.files

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(rail_env.files, "tempfile", read_only_tempfile())
    res = call_main(capsys, evaluate.main, "--placement", "secondary", "--controllers", "passive")
    folder = Path("runs") / "eval-secondary"
    assert (
        res.returncode == 2
        and (
            f"evaluate.py: error: the evaluation folder {folder}: cannot write in it (Read-only "
            "file system); give --out a folder that can be written"
        )
        in res.stderr
    )
    res = call_main(capsys, evaluate.main, "--placement", "secondary", "--out", "elsewhere")
    assert res.returncode == 2 and "(Read-only file system)\n" in res.stderr  # --out: no hint


def test_histories_hold_the_episodes_as_the_equations_of_motion_say(tmp_path, capsys):
    """--histories: a file per controller, scenario and episode. Its columns obey the
    paper's equations (1)-(3) with Table I's values typed in conftest, so each holds what
    its header says, in SI; its coach acceleration read by python -m rail_env.comfort
    gives the a_w the evaluation reports; an evaluation without the flag removes them."""
    import csv

    from conftest import C1, C2, K1, K2

    from rail_env import comfort

    out = tmp_path / "eval"
    argv = ["--placement", "both", "--controllers", "passive,pid", "--episodes", "2"]
    argv.append("--no-figures")
    assert call_main(capsys, evaluate.main, *argv, "--histories", "--out", str(out)).returncode == 0
    expected = {
        f"{c}-{sc}-{k}{kind}.csv"
        for c in ("passive", "pid")
        for sc, n in (("step", 1), ("bump", 2), ("random", 2))
        for k in range(n)
        for kind in ("", "-accel")
    }
    assert {p.name for p in (out / "histories").iterdir()} == expected
    assert "Each episode's time histories are in histories/" in (out / "report.md").read_text()

    def columns(path):
        rows = list(csv.reader(path.open()))
        return {h: np.array([float(r[i]) for r in rows[1:]]) for i, h in enumerate(rows[0])}

    for name in ("pid-random-1.csv", "pid-step-0.csv", "passive-bump-0.csv"):
        c = columns(out / "histories" / name)
        u = [c[f"{m}_displacement (m)"] for m in ("coach", "frame", "wheel")]
        v = [c[f"{m}_velocity (m/s)"] for m in ("coach", "frame", "wheel")]
        a = [c[f"{m}_accel (m/s²)"] for m in ("coach", "frame", "wheel")]
        fs, fp = c["secondary_force (N)"], c["primary_force (N)"]  # each pushes its upper mass up
        np.testing.assert_allclose(c["secondary_stroke (m)"], u[0] - u[1], rtol=0, atol=1e-10)
        np.testing.assert_allclose(c["time (s)"], 0.01 * np.arange(1, c["time (s)"].size + 1))
        residuals = (
            M1 * a[0] + C1 * (v[0] - v[1]) + K1 * (u[0] - u[1]) - fs,
            M2 * a[1] + C1 * (v[1] - v[0]) + C2 * (v[1] - v[2]) + K1 * (u[1] - u[0])
            + K2 * (u[1] - u[2]) + fs - fp,
            M3 * a[2] + C2 * (v[2] - v[1]) + K2 * (u[2] - u[1]) + K3 * (u[2] - c["track (m)"]) + fp,
        )  # fmt: skip
        for residual, mass, acc in zip(residuals, (M1, M2, M3), a, strict=True):
            assert np.abs(residual).max() <= 1e-6 * mass * np.abs(acc).max(), name
        # the ideal actuator's force is held over each step: its work, the force times
        # its stroke's change since the row before (the bogie at rest before the first;
        # the file's 10 digits round both)
        for loop, stroke in (("secondary", u[0] - u[1]), ("primary", u[1] - u[2])):
            held_work = c[f"{loop}_force (N)"] * np.diff(stroke, prepend=0.0)
            scale = np.abs(held_work).max() + 1e-300
            np.testing.assert_allclose(c[f"{loop}_work (J)"], held_work, rtol=0, atol=1e-6 * scale)
            # without regeneration it draws that work where it is positive, nothing else
            drawn = np.clip(c[f"{loop}_work (J)"], 0.0, None)
            np.testing.assert_array_equal(c[f"{loop}_drawn (J)"], drawn)
    assert (
        np.abs(columns(out / "histories" / "pid-random-0.csv")["secondary_force (N)"]).max() > 100
    )
    table = json.loads((out / "metrics.json").read_text())["rows"]
    for controller in ("passive", "pid"):
        reported = next(
            r["mean"]
            for r in table
            if (r["controller"], r["scenario"], r["metric"])
            == (controller, "random", "weighted_rms_accel")
        )
        records = [out / "histories" / f"{controller}-random-{k}-accel.csv" for k in range(2)]
        read = [call_main(capsys, comfort.main, str(path), "--json") for path in records]
        a_w = np.mean([json.loads(r.stdout)["weighted_rms_accel"] for r in read])
        assert json.loads(read[0].stdout)["fs"] == 1000.0
        # The passive bogie's to 0.03 %. The PID's force is held over each 10-ms step,
        # so the coach acceleration ripples with the control period; the env's a_w reads
        # its filter at the control instants, one phase of that ripple, the record's
        # averages over all (0.98 % apart here; benchmarks/aw_accuracy.py).
        assert a_w == pytest.approx(reported, rel=1e-3 if controller == "passive" else 2e-2)
    assert call_main(capsys, evaluate.main, *argv, "--histories", "--out", str(out)).returncode == 0
    assert {p.name for p in out.iterdir() if p.name.startswith(".")} == set()  # none left
    assert call_main(capsys, evaluate.main, *argv, "--out", str(out)).returncode == 0
    assert not (out / "histories").exists()  # the same evaluation's, replaced whole


def test_histories_never_replace_a_folder_no_evaluation_wrote(baselines, tmp_path, capsys):
    """A histories/ of the user's own in the --out folder: refused before the episodes
    run, and, should one appear while they run, before any file moves in."""
    out = tmp_path / "eval"
    (out / "histories").mkdir(parents=True)
    (out / "histories" / "mine.csv").write_text("my measurements\n")
    argv = ["--placement", "secondary", "--controllers", "passive", "--episodes", "1"]
    res = call_main(capsys, evaluate.main, *argv, "--histories", "--out", str(out))
    assert (
        res.returncode == 2
        and (
            f"evaluate.py: error: {out / 'histories'} is a folder of files no evaluation there "
            "wrote; move it away, or give --out another folder"
        )
        in res.stderr
    )
    from agents.evaluation import ForeignFolder

    with pytest.raises(ForeignFolder, match="no evaluation there wrote"):
        write_outputs(baselines, out, histories=True)
    assert sorted(p.name for p in out.rglob("*")) == ["histories", "mine.csv"]
    assert (out / "histories" / "mine.csv").read_text() == "my measurements\n"


@pytest.mark.parametrize(("actuator", "tau"), [("ideal", 0.0), ("lag", 1 / 60), ("lag", 0.05)])
def test_the_actuators_work_is_the_integral_of_force_times_stroke_rate(actuator, tau):
    """Each actuator's work per step against SciPy's integral of its force times its
    stroke rate, along the ride solved with equations (1)-(3) written out in conftest
    (its forces held over each 0.1 s, jumping between): to the integrator's error where
    the force is held over the step (ideal; 1e-5 of the largest step's work), within
    0.5 % of it where it lags (1/60 s, the env's default, and 50 ms: its exponential
    within the step, the stroke a cubic)."""
    from agents.rollout import ActionReplay, run_episodes

    rng = np.random.default_rng(3)
    commands = np.repeat(rng.uniform(-1, 1, (20, 2)), 10, axis=0)  # 0.1 s each, both
    force_max = 12e3  # N: SuspensionLimits' default
    amplitude, step_time = 0.005, 0.35  # m, s

    def rates(t, y, command, level):
        force = command * force_max if actuator == "ideal" else y[6:8]
        motion = bogie_rates(y[:6], force[0], force[1], level)
        stroke_rates = [y[3] - y[4], y[4] - y[5]]  # secondary u1 - u2, primary u2 - u3
        lag = [] if actuator == "ideal" else list((command * force_max - y[6:8]) / tau)
        return [*motion, *lag, *(force * np.array(stroke_rates))]

    n_force = 0 if actuator == "ideal" else 2
    solved = solved_ride(rates, 8 + n_force, commands, amplitude, step_time, atol=1e-12)
    exact = np.diff(np.vstack([np.zeros(2), solved[:, -2:]]), axis=0)  # J per step
    kw = {"placement": "both", "actuator": actuator, "track": "step", "step_time": step_time,
          "step_amplitude": amplitude, "episode_seconds": len(commands) * 0.01}  # fmt: skip
    if actuator == "lag":
        kw["actuator_options"] = {"time_constant": tau}
    episodes = run_episodes(ActionReplay(commands[:, None, :].astype(np.float32)), kw, [0])
    work = episodes.work[:, 0, :]
    largest = np.abs(exact).max()
    np.testing.assert_allclose(
        work, exact, rtol=0, atol=(1e-5 if actuator == "ideal" else 5e-3) * largest
    )
    seconds = len(commands) * 0.01
    positive = np.clip(exact, 0, None).sum() / seconds  # W: the work put in, none recovered
    assert episodes.actuator_power()[0] == pytest.approx(positive, rel=3e-3)
    assert episodes.net_actuator_power()[0] == pytest.approx(exact.sum() / seconds, rel=3e-3)
    assert positive > exact.sum() / seconds > 0  # some steps' work is negative


def test_the_servo_s_work_and_supply_energy_are_the_integrals_of_its_equations():
    """Both servos driven open-loop over a track step that falls inside a control step,
    their load pressures to 0.9 of the supply: each step's work on the bogie (A P_L
    times the stroke rate) and energy drawn from the supply (P_s |Q|, Q the valve's
    flow) against SciPy's DOP853 at 1e-12 on equations (1)-(3) and the servo written out
    in conftest, the two integrals as states. Measured: within 3.0e-6 of the largest
    step's work and 1.5e-5 of the largest step's draw (tested to 1e-4, which a draw
    0.5 % off fails)."""
    from agents.rollout import ActionReplay, run_episodes

    servo = Servo()
    area, ps = servo.area, servo.ps
    amplitude, step_time = 3e-4, 0.0123

    def rates(t, y, command, level):
        v1, v2, v3, spool_s, p_s, spool_p, p_p = y[3:10]
        stroke_rates = (v1 - v2, v2 - v3)
        return [*bogie_rates(y[:6], area * p_s, area * p_p, level),
                *servo.rates(spool_s, p_s, command[0], stroke_rates[0]),
                *servo.rates(spool_p, p_p, command[1], stroke_rates[1]),
                area * p_s * stroke_rates[0], area * p_p * stroke_rates[1],
                ps * abs(servo.valve_flow(spool_s, p_s)),
                ps * abs(servo.valve_flow(spool_p, p_p))]  # fmt: skip

    commands = np.random.default_rng(7).uniform(-0.4, 0.4, (60, 2)).astype(np.float32)
    atol = [1e-13] * 3 + [1e-11] * 3 + [1e-16, 1e-4] * 2 + [1e-10] * 4
    solved = solved_ride(rates, 14, commands, amplitude, step_time, atol)
    exact = np.diff(np.vstack([np.zeros(4), solved[:, 10:]]), axis=0)  # J per step
    assert 0.7 < np.abs(area * solved[:, [7, 9]]).max() / servo.f_max < 1  # nonlinear
    kw = {"placement": "both", "actuator": "hydraulic", "track": "step",
          "step_time": step_time, "step_amplitude": amplitude,
          "episode_seconds": len(commands) * 0.01}  # fmt: skip
    episodes = run_episodes(ActionReplay(commands[:, None, :]), kw, [0])
    work, drawn = episodes.work[:, 0, :], episodes.drawn[:, 0, :]
    for got, want in ((work, exact[:, :2]), (drawn, exact[:, 2:])):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * np.abs(want).max())
    assert work.min() < 0 < work.max()  # the oil column gives some back
    seconds = len(commands) * 0.01
    assert episodes.actuator_power()[0] == pytest.approx(exact[:, 2:].sum() / seconds, 1e-4)
    assert episodes.net_actuator_power()[0] == pytest.approx(exact[:, :2].sum() / seconds, 1e-4)
