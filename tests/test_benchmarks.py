"""The benchmark scripts still run against today's API (tiny sizes; no timing is judged)."""

import errno
import json
import os
import sys
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import bench_env
from ppo_vs_baselines import summarise


@pytest.mark.parametrize("step_infos", [True, False])
def test_bench_env_measures_the_sb3_face(step_infos):
    assert bench_env.sb3_rate(4, 1, step_infos) > 0


def test_bench_env_measures_single_batched_and_naive():
    assert bench_env.single_env_rate("QuarterBogie-v0", 5, 1, track="random") > 0
    assert bench_env.batched_rate(4, 1, track="random", preview_seconds=0.1) > 0
    assert bench_env.naive_scipy_rate(2, 1) > 0
    one, many, ratio = bench_env.interleaved_ratio(4, 1, 5, track="random")  # one pair
    assert min(one, many) > 0 and ratio == pytest.approx(many / one, rel=1e-12)


def test_bench_startup_cases_run_against_todays_api():
    import bench_startup

    assert "Pendulum-v1, gym.make" in bench_startup.CASES  # the reference the ratios need
    for code in bench_startup.CASES.values():  # here, not in new processes: only the API
        exec(compile(code, "bench_startup case", "exec"), {})


@pytest.mark.parametrize(
    "name",
    ["aw_accuracy", "bench_integrator", "comfort_floor", "ppo_vs_baselines", "preview_error"],
)
def test_the_other_benchmarks_import(name):
    module = __import__(name)
    assert callable(module.main)


def test_bench_records_runs_every_reader_on_every_record(capsys):
    import bench_records

    results = bench_records.main(["--rows", "50", "--repeats", "1"])
    assert len(results) == 5 and all(len(r) == 3 and min(r.values()) > 0 for r in results.values())
    assert "50 rows, medians of 1 runs" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("name", "argv", "message"),
    [
        ("ppo_vs_baselines", ["--placements", "roof"], "invalid choice: 'roof'"),
        ("ppo_vs_baselines", ["--actuator", "magnet"], "invalid choice: 'magnet'"),
        ("ppo_vs_baselines", ["--episodes", "0"], "--episodes must be >= 1, got 0"),
        ("ppo_vs_baselines", ["--seeds", "0", "-1"], "--seeds must be >= 0"),
        ("ppo_vs_baselines", ["--seeds", "1", "1"], "--seeds must differ, got [1, 1]"),
        ("ppo_vs_baselines", ["--runs", "runs/a", "runs/./a"], "--runs must differ"),
        ("ppo_vs_baselines", ["--preview-error", "0.001"], "measure a preview: give --preview"),
        ("ppo_vs_baselines", ["--preview-offset", "nan"], "--preview-offset must be a finite"),
        ("ppo_vs_baselines", ["--timesteps", "0"], "--timesteps must be >= 1, got 0"),
        ("ppo_vs_baselines", ["--gains-dir", "no/such/dir"], "is not a folder"),
        ("ppo_vs_baselines", ["--preview", "-1"], "preview_seconds must be a finite number"),
        ("comfort_floor", ["--placements", "roof"], "invalid choice: 'roof'"),
        ("comfort_floor", ["--episodes", "0"], "--episodes must be in [1, 1000], got 0"),
        ("comfort_floor", ["--episodes", "5000"], "--episodes must be in [1, 1000], got 5000"),
        ("comfort_floor", ["--force-scale", "0"], "--force-scale must be a finite number > 0"),
        ("comfort_floor", ["--force-scale", "nan"], "--force-scale must be a finite number > 0"),
        ("comfort_floor", ["--gains-dir", "no/such/dir"], "is not a folder"),
        ("ppo_vs_baselines", ["--episodes", "5000"], "--episodes must be at most 1000"),
        ("ppo_vs_baselines", ["--random-track", "fra9@30"], "--random-track fra9@30: unknown"),
        ("preview_error", ["--placements", "roof"], "invalid choice: 'roof'"),
        ("preview_error", ["--episodes", "0"], "--episodes must be in [1, 1000], got 0"),
        ("other_algorithms", ["--episodes", "0"], "--episodes must be in [1, 1000], got 0"),
        ("aw_accuracy", ["--episodes", "0"], "--episodes must be in [1, 1000], got 0"),
        ("aw_accuracy", ["--controllers", "pid,fuzzy"], "unknown controller(s) ['fuzzy']"),
        ("aw_accuracy", ["--placement", "roof"], "invalid choice: 'roof'"),
        ("other_algorithms", ["--seed", "-1"], "--seed must lie in [0, 899984], got -1"),
        ("other_algorithms", ["--algorithms", "ddpg"], "invalid choice: 'ddpg'"),
        ("bench_records", ["--rows", "1"], "--rows must be >= 2, got 1"),
    ],
)
def test_benchmarks_refuse_bad_arguments_before_any_work(name, argv, message, monkeypatch, capsys):
    module = __import__(name)
    monkeypatch.setattr(sys, "argv", [f"{name}.py", *argv])
    with pytest.raises(SystemExit) as stop:
        module.main()
    assert stop.value.code == 2 and message in capsys.readouterr().err


def test_ppo_vs_baselines_refuses_a_killed_training_s_folder_before_any_training(
    tmp_path, monkeypatch, capsys
):
    """A run folder with a config.yaml and no model.zip (a training killed): train.py
    would refuse it after the other trainings had started; it is named at once."""
    import ppo_vs_baselines

    monkeypatch.chdir(tmp_path)
    killed = Path("runs/ppo-secondary-ideal-s1")
    killed.mkdir(parents=True)
    (killed / "config.yaml").write_text("a killed training's\n")
    monkeypatch.setattr(
        sys, "argv", ["ppo_vs_baselines.py", "--placements", "secondary", "--seeds", "0", "1"]
    )
    monkeypatch.setattr(ppo_vs_baselines, "train_runs", lambda *a, **k: pytest.fail("trained"))
    with pytest.raises(SystemExit) as stop:
        ppo_vs_baselines.main()
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"{killed} holds a training that never saved a model" in err


def test_ppo_vs_baselines_says_what_the_hydraulic_passive_row_is(tmp_path, monkeypatch, capsys):
    """With the servo's valve closed the cylinder locks the suspension: the printed
    passive row is not the passive bogie, and the table says so."""
    import ppo_vs_baselines

    import train
    from agents.evaluation import HYDRAULIC_PASSIVE_NOTE

    config = tmp_path / "tiny.yml"
    config.write_text(
        "default: {n_steps: 64, batch_size: 64, n_epochs: 1, env: {episode_seconds: 1.0}}\n"
    )
    tiny = ["--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1", "--evaluations", "1"]
    args = ["--placement", "secondary", "--actuator", "hydraulic", "--out", str(tmp_path / "h")]
    run = train.main([*args, "--config", str(config), *tiny, "--no-progress"])
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["x", "--runs", str(run), "--episodes", "1"])
    ppo_vs_baselines.main()
    table = capsys.readouterr().out.split("secondary / hydraulic", 1)[1]
    assert "  passive" in table and f"  note: {HYDRAULIC_PASSIVE_NOTE}" in table


def test_ppo_vs_baselines_scores_given_runs_and_refuses_a_mix(tmp_path, monkeypatch, capsys):
    import json

    import ppo_vs_baselines

    import train

    config = tmp_path / "tiny.yml"
    config.write_text(
        "default: {n_steps: 64, batch_size: 64, n_epochs: 1, env: {episode_seconds: 1.0}}\n"
    )
    tiny = ["--timesteps", "256", "--n-envs", "4", "--eval-episodes", "1", "--evaluations", "1"]
    runs = []
    for placement, seed in (("secondary", 0), ("secondary", 1), ("primary", 0)):
        out = tmp_path / f"{placement}-{seed}"
        args = ["--placement", placement, "--seed", str(seed), "--out", str(out)]
        if placement == "primary":  # another env in two ways
            config.write_text(
                config.read_text().replace("env: {", "env: {reward_weights: {effort: 0.002}, ")
            )
        runs.append(train.main([*args, "--config", str(config), *tiny, "--no-progress"]))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["x", "--runs", *map(str, runs[:2]), "--episodes", "1"])
    ppo_vs_baselines.main()
    # the shipped gains' tracks, but in 10-s episodes: each one starts at rest
    printed = capsys.readouterr().out
    assert (
        "were tuned on random tracks, fra4 at 30 m/s, in 10-s episodes, and PPO trained "
        "on random tracks, fra4 at 30 m/s, in 1-s episodes: not the same tracks" in printed
    )
    (first,) = (tmp_path / "runs").glob("ppo_vs_baselines-ideal-runs-*.json")
    assert first.name.startswith("ppo_vs_baselines-ideal-runs-secondary-0+1-")
    report = json.loads(first.read_text())
    assert [r["run"] for r in report["secondary"]["ppo"]] == [str(r) for r in runs[:2]]
    assert set(report["secondary"]) >= {"pid", "lqg", "mpc"}
    assert "stop contacts  power (W)" in printed  # the actuators' mean power, as evaluate's
    assert report["secondary"]["passive"]["actuator_power"] == 0.0
    assert report["secondary"]["pid"]["actuator_power"] > 0.0
    pid = report["secondary"]["pid"]  # what it draws: its work where positive, at least
    assert pid["actuator_power"] >= max(0.0, pid["net_actuator_power"])
    # On another line: its own file, and the PID's a_w that of a plain env on those tracks
    from agents import make_controller
    from rail_env.scenarios import eval_seeds

    argv = ["x", "--runs", *map(str, runs[:2]), "--episodes", "1", "--random-track", "fra1@20"]
    monkeypatch.setattr(sys, "argv", argv)
    ppo_vs_baselines.main()
    (line_file,) = (tmp_path / "runs").glob("ppo_vs_baselines-ideal-runs-*-fra1@20.json")
    line = json.loads(line_file.read_text())
    pid = make_controller("pid", gym.make("QuarterBogie-v0"))
    env = gym.make(
        "QuarterBogie-v0", track="random", spectrum="fra1", speed=20.0, episode_seconds=1
    )
    obs, _ = env.reset(seed=eval_seeds(1, 5000)[0])
    done = False
    while not done:
        obs, _, _, done, info = env.step(pid.predict(obs)[0])
    expected = info["episode_weighted_rms_accel"]
    assert line["secondary"]["pid"]["weighted_rms_accel"] == pytest.approx(expected, rel=1e-9)
    assert (
        line["secondary"]["pid"]["weighted_rms_accel"]
        > report["secondary"]["pid"]["weighted_rms_accel"]
    )  # FRA 1 is the roughest class
    # Other runs go to a file of their own: the first's numbers stay, and the same runs
    # in the other order are the same file.
    monkeypatch.setattr(sys, "argv", ["x", "--runs", str(runs[2]), "--episodes", "1"])

    def warned(main):  # what main() shows of the warnings, the others being ignored
        with warnings.catch_warnings(record=True) as caught:
            main()
        return " ".join(str(w.message) for w in caught)

    said = warned(ppo_vs_baselines.main)
    (other,) = (tmp_path / "runs").glob("ppo_vs_baselines-ideal-runs-primary-0-*.json")
    both = json.loads(other.read_text())
    assert set(both) == {"primary"} and json.loads(first.read_text()) == report
    argv = ["x", "--runs", str(runs[1]), str(runs[0]), "--episodes", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    ppo_vs_baselines.main()
    assert sorted((tmp_path / "runs").glob("*.json")) == sorted([first, line_file, other])
    again = json.loads(first.read_text())["secondary"]
    assert sorted(again.pop("ppo"), key=str) == sorted(report["secondary"]["ppo"], key=str)
    assert again == {k: v for k, v in report["secondary"].items() if k != "ppo"}
    # That run's cheaper effort is not what the shipped gains were tuned for: it says so.
    assert "the pid gains of" in said and "reward_weights.effort 0.002 here, 0.02 tuned" in said
    # The same gains from a --gains-dir, recorded as tuned for that cost: the same figures,
    # their file named, and no warning for the PID.
    from agents.base import load_gains

    record = load_gains("pid", "primary", "ideal")
    record["env"]["reward_weights"] = {"effort": 0.002}
    (tmp_path / "gains").mkdir()
    (tmp_path / "gains" / "pid-primary-ideal.json").write_text(json.dumps(record))
    argv = ["x", "--runs", str(runs[2]), "--episodes", "1", "--gains-dir", str(tmp_path / "gains")]
    monkeypatch.setattr(sys, "argv", argv)
    said = warned(ppo_vs_baselines.main)
    own = json.loads(other.read_text())
    assert own["primary"]["pid"].pop("gains") == str(tmp_path / "gains" / "pid-primary-ideal.json")
    assert own["primary"]["pid"] == both["primary"]["pid"]
    assert "the pid gains of" not in said and "the skyhook gains of" in said
    # A run trained on another line than the shipped gains were tuned on: said, with the
    # commands that tune them on its tracks and score against those.
    import shutil

    german = tmp_path / "german-high"
    shutil.copytree(runs[0], german)
    kept = yaml.safe_load((german / "config.yaml").read_text())
    kept["env"].update(spectrum="german-high", speed=40.0)
    (german / "config.yaml").write_text(yaml.safe_dump(kept))
    monkeypatch.setattr(sys, "argv", ["x", "--runs", str(german), "--episodes", "1"])
    capsys.readouterr()
    ppo_vs_baselines.main()
    (note,) = [x for x in capsys.readouterr().out.splitlines() if "not the same tracks" in x]
    assert "pid (" in note and "skyhook (" in note and "lqr (" in note
    assert "and PPO trained on random tracks, german-high at 40 m/s" in note
    assert "--controller pid --placement secondary --actuator ideal --track random" in note
    assert note.endswith(
        f"then python benchmarks/ppo_vs_baselines.py --runs {german} --gains-dir DIR"
    )
    for mixed in ([runs[0], runs[2]], [runs[2], runs[0]]):  # either order
        monkeypatch.setattr(sys, "argv", ["x", "--runs", *map(str, mixed)])
        with pytest.raises(SystemExit) as stop:
            ppo_vs_baselines.main()
        assert stop.value.code == 2
    assert "they differ in ['placement', 'reward_weights']" in capsys.readouterr().err
    # A finished run of another budget is not reused for the --timesteps asked.
    shutil.copytree(runs[0], tmp_path / "runs" / "ppo-secondary-ideal-s0")
    argv = ["x", "--placements", "secondary", "--seeds", "0", "--timesteps", "512"]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as stop:
        ppo_vs_baselines.main()
    assert stop.value.code == 2
    assert "holds a run of 256 steps, not the --timesteps 512 asked" in capsys.readouterr().err
    # Nor is one that Ctrl-C stopped short of its budget (it saved a model.zip too).
    stopped = tmp_path / "runs" / "ppo-secondary-ideal-s0"
    config_file = stopped / "config.yaml"
    config_file.write_text(config_file.read_text().replace("timesteps: 256", "timesteps: 10000"))
    monkeypatch.setattr(sys, "argv", argv[:-2])
    with pytest.raises(SystemExit) as stop:
        ppo_vs_baselines.main()
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert (
        "is at 256 of its 10,000 steps (interrupted, or still training)" in err
        and "--resume" in err
    )


class FakeTraining:
    """A train.py process that ends when told (SIGINT: it saves) or when ``code`` is set."""

    def __init__(self, command):
        self.command, self.signals, self.code = command, [], None

    def poll(self):
        return self.code

    @property
    def returncode(self):
        return self.code

    def send_signal(self, signum):
        self.signals.append(signum)
        self.code = 130

    def wait(self):
        return self.code


def test_ppo_vs_baselines_on_another_line_with_a_measured_preview_and_noise(
    tmp_path, monkeypatch, capsys
):
    """--random-track with a preview run, its preview's error and sensor noise: the
    preview MPC's a_w is a plain env's with all three on that line's held-out track."""
    import ppo_vs_baselines

    import train
    from agents import make_controller
    from rail_env.scenarios import eval_seeds

    config = tmp_path / "tiny.yml"
    config.write_text(
        "default: {n_steps: 64, batch_size: 64, n_epochs: 1, env: {episode_seconds: 1.0}}\n"
    )
    tiny = ["--config", str(config), "--timesteps", "128", "--n-envs", "2"]
    tiny += ["--eval-episodes", "1", "--evaluations", "1", "--no-progress"]
    run = train.main(
        ["--placement", "secondary", "--preview", "0.1", "--out", str(tmp_path / "run"), *tiny]
    )
    monkeypatch.chdir(tmp_path)
    argv = ["x", "--runs", str(run), "--episodes", "1", "--random-track", "fra2@25"]
    argv += ["--preview-error", "0.0005", "--sensor-noise", "0.05"]
    monkeypatch.setattr(sys, "argv", argv)
    ppo_vs_baselines.main()
    header = "(1 held-out random tracks: fra2 @ 25 m/s; sensor noise 0.05; preview_error 0.0005 m)"
    assert header in capsys.readouterr().out  # what every policy ran with, said
    (written,) = (tmp_path / "runs").glob("ppo_vs_baselines-*.json")
    assert "fra2@25" in written.name and "noise0.05" in written.name
    rows = json.loads(written.read_text())["secondary"]
    kwargs = {"preview_seconds": 0.1, "preview_error": 0.0005, "sensor_noise": 0.05}
    env = gym.make(
        "QuarterBogie-v0",
        track="random",
        spectrum="fra2",
        speed=25.0,
        episode_seconds=1,
        **kwargs,
    )
    # designed for the line the run trained on, as the script builds it
    mpc = make_controller("preview_mpc", gym.make("QuarterBogie-v0", episode_seconds=1, **kwargs))
    obs, _ = env.reset(seed=eval_seeds(1, 5000)[0])
    done = False
    while not done:
        obs, _, _, done, info = env.step(mpc.predict(obs)[0])
    expected = info["episode_weighted_rms_accel"]
    # (a batch's programme stops at its own tolerance: 1e-7 apart at most)
    assert rows["preview_mpc"]["weighted_rms_accel"] == pytest.approx(expected, rel=1e-6)
    # (without the noise, 1.4 % lower; without the error, 14 %: each reached it)


def test_ppo_vs_baselines_stops_its_trainings_so_they_save(tmp_path, monkeypatch, capsys):
    """Ctrl-C: the trainings got it from the terminal; one that has not ended in the grace
    time gets SIGINT. A failed training stops the others the same way. A SIGTERM to this
    process alone (it ended it at once, before, the trainings running on unowned) sends
    each a SIGINT, so they save, and exits 143."""
    import signal

    import ppo_vs_baselines

    made = []

    def popen(command):
        made.append(FakeTraining(command))
        return made[-1]

    sleeps = []

    def sleep(seconds):
        sleeps.append(seconds)
        if len(sleeps) == 1:
            raise KeyboardInterrupt
        made[0].code = 130  # the first saved and ended on its own

    monkeypatch.setattr(ppo_vs_baselines.subprocess, "Popen", popen)
    monkeypatch.setattr(ppo_vs_baselines.time, "sleep", sleep)
    monkeypatch.setattr(ppo_vs_baselines, "GRACE_SECONDS", 0.2)
    cases = [("secondary", 0, tmp_path / "s0"), ("secondary", 1, tmp_path / "s1")]
    with pytest.raises(SystemExit) as stop:
        ppo_vs_baselines.train_runs(cases, "ideal", jobs=2)
    assert stop.value.code == 130
    assert made[0].signals == [] and made[1].signals == [signal.SIGINT]
    err = capsys.readouterr().err
    assert f"python train.py --resume {tmp_path / 's0'}" in err
    assert f"python train.py --resume {tmp_path / 's1'}" in err

    made.clear()
    monkeypatch.setattr(ppo_vs_baselines.time, "sleep", lambda seconds: None)

    def failing(command):
        made.append(FakeTraining(command))
        if len(made) == 1:
            made[-1].code = 1  # the first fails at once
        return made[-1]

    monkeypatch.setattr(ppo_vs_baselines.subprocess, "Popen", failing)
    with pytest.raises(SystemExit, match=r"training .*s0 failed \(exit code 1\)"):
        ppo_vs_baselines.train_runs(cases, "ideal", jobs=2)
    assert made[1].signals == [signal.SIGINT]  # saved, not terminated

    import os
    import threading

    if threading.current_thread() is not threading.main_thread():
        return  # signals reach the main thread only
    made.clear()
    before = signal.getsignal(signal.SIGTERM)

    def terminated(seconds):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):  # the handler runs, and raises, in here
            pass

    monkeypatch.setattr(ppo_vs_baselines.subprocess, "Popen", popen)
    monkeypatch.setattr(ppo_vs_baselines.time, "sleep", terminated)
    with pytest.raises(SystemExit) as stop:
        ppo_vs_baselines.train_runs(cases, "ideal", jobs=2)
    assert stop.value.code == 143
    assert [m.signals for m in made] == [[signal.SIGINT], [signal.SIGINT]]  # told at once
    assert signal.getsignal(signal.SIGTERM) == before


def test_other_algorithms_train_and_score_as_ppo_is_scored(tmp_path, monkeypatch, capsys):
    """A tiny SAC (no gradient step yet) is scored beside the PID and LQG on held-out
    tracks; RecurrentPPO without sb3-contrib stops before any work, naming the package."""
    import other_algorithms

    monkeypatch.setattr(other_algorithms, "ROOT", tmp_path)
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))  # where SB3's default logger writes
    argv = ["--algorithms", "sac", "--timesteps", "64", "--episodes", "1"]
    results = other_algorithms.main(argv)
    assert list(temp.glob("SB3-*")) == []  # no empty log folder left behind
    assert set(results) == {"pid", "lqg", "sac"} and results["sac"]["train_seconds"] > 0
    out = capsys.readouterr().out
    assert "secondary, seed 0, 1 held-out random tracks" in out and "sac" in out
    # named for its budget and track count, so the default run's file is kept
    name = "other_algorithms-secondary-sac-s0-t64-ep1.json"
    saved = json.loads((tmp_path / "runs" / name).read_text())
    assert saved["results"]["pid"] == results["pid"]
    lqg = other_algorithms.make_controller("lqg", gym.make("QuarterBogie-v0", track="random"))
    assert results["lqg"] == summarise(lqg, {"track": "random", "observation": "sensors"}, 1)
    try:
        import sb3_contrib  # noqa: F401
    except ImportError:
        with pytest.raises(SystemExit, match="recurrent_ppo needs sb3-contrib"):
            other_algorithms.main(["--algorithms", "recurrent_ppo", "--timesteps", "64"])


def test_the_benchmarks_results_keep_other_placements_and_counts(tmp_path):
    """comfort_floor.py and preview_error.py's file: another run's placements stay in it,
    and another episode count is a file of its own (it overwrote the whole file)."""
    from comfort_floor import write_results

    write_results("floor", 16, {"secondary": {"pid": 0.1}, "both": {"pid": 0.2}}, tmp_path)
    path = write_results("floor", 16, {"both": {"pid": 0.09}}, tmp_path)
    assert json.loads(path.read_text()) == {
        "episodes": 16,
        "results": {"secondary": {"pid": 0.1}, "both": {"pid": 0.09}},
    }
    fewer = write_results("floor", 4, {"primary": {"pid": 0.3}}, tmp_path)
    assert fewer.name == "floor-ep4.json" and path.name == "floor.json"
    assert json.loads(fewer.read_text())["results"] == {"primary": {"pid": 0.3}}
    assert json.loads(path.read_text())["results"]["secondary"] == {"pid": 0.1}


def test_comfort_floor_s_stronger_actuator_prices_a_newton_as_its_docstring_says():
    """``--force-scale 2``: both limits 24 kN, and the same force (6 kN, half the
    nominal command, a quarter of the scaled one) costs a quarter of the effort term,
    so weight 0.02 / S² is the nominal reward's price."""
    import comfort_floor

    assert comfort_floor.scaled_limits(1.0) == {}
    terms, forces = [], []
    for scale, command in ((1.0, 0.5), (2.0, 0.25)):
        limits = comfort_floor.scaled_limits(scale)
        env = gym.make("QuarterBogie-v0", placement="both", track="step", limits=limits)
        assert env.get_wrapper_attr("config").limits.force_max("both") == (12e3 * scale,) * 2
        env.reset(seed=0)
        _, _, _, _, info = env.step([command, command])
        terms.append(info["reward_terms"]["effort"])
        forces.append(info["force"])
    assert forces[1] == pytest.approx(forces[0], rel=1e-12)
    assert forces[0] == pytest.approx([6e3, 6e3], rel=1e-12)
    assert terms[1] == pytest.approx(terms[0] / 4, rel=1e-12)


def test_comfort_floor_s_per_line_design_designs_each_track_s_controller_for_its_line():
    """The per-line column: on FRA 4 at 30 m/s (the env's own line) it is the plain
    column's LQG; on FRA 5 at 40 m/s its LQG is the one designed for FRA 5 at 40 m/s
    (that design's own a_w on the track), not the FRA 4 design's."""
    import comfort_floor
    from ppo_vs_baselines import random_tracks

    from agents import LQGController
    from agents.rollout import run_episodes

    kw = {"placement": "secondary", "episode_seconds": 1.0}
    env = gym.make("QuarterBogie-v0", **kw)
    own = comfort_floor.a_w_per_line(LQGController.from_env, kw, 1)
    assert own == pytest.approx(comfort_floor.a_w(LQGController.from_env(env), kw, 1), rel=1e-12)
    seeds, options = random_tracks(2)
    assert (options[1]["spectrum"], options[1]["speed"]) == ("fra5", 40.0)
    fra5 = gym.make("QuarterBogie-v0", **kw, spectrum="fra5", speed=40.0)
    by_line = [LQGController.from_env(env), LQGController.from_env(fra5)]
    expected = [
        run_episodes(c, kw, [s], [o], dense=False).weighted_rms_accel()[0]
        for c, s, o in zip(by_line, seeds, options, strict=True)
    ]
    per_line = comfort_floor.a_w_per_line(LQGController.from_env, kw, 2)
    assert per_line == pytest.approx(sum(expected) / 2, rel=1e-12)
    assert per_line != pytest.approx(comfort_floor.a_w(by_line[0], kw, 2), rel=1e-4)


def test_aw_accuracy_s_exact_a_w_is_the_passive_bogie_s_and_a_sine_s():
    """The passive bogie's acceleration has no steps: its exact a_w, the env's reading
    and the 1-kHz record's agree. The exact one's weighting, of the 20-kHz record in
    frequency, gives ISO's table factor for a sine (8 Hz: 1.036, the same function)."""
    import aw_accuracy
    import numpy as np

    from agents import make_controller
    from rail_env.comfort import weighted_rms

    kw = {"placement": "secondary"}
    passive = make_controller("passive", gym.make("QuarterBogie-v0", **kw))
    figures = aw_accuracy.a_w_three_ways(passive, kw, [1_000_000])
    assert figures["env"] == pytest.approx(figures["exact"], rel=1e-3)
    assert figures["record"] == pytest.approx(figures["exact"], rel=1e-3)
    t = np.arange(1, 200_001) / 20_000.0
    assert weighted_rms(np.sin(2 * np.pi * 8.0 * t), 20_000.0) * np.sqrt(2) == pytest.approx(
        1.036, rel=2e-3
    )


def test_a_benchmark_s_report_on_a_full_disk_goes_to_stdout(tmp_path, monkeypatch, capsys):
    """A run of hours is not lost to a full disk at its last write: the JSON is printed,
    and one line says why (it was a traceback, the JSON lost)."""
    import doctest

    import report
    from comfort_floor import write_results

    assert doctest.testmod(report).failed == 0  # benchmarks/ is not among the doctest paths

    def full(path, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(report, "write_text_atomic", full)
    with pytest.raises(SystemExit) as stop:
        write_results("floor", 16, {"secondary": {"pid": 0.1}}, tmp_path)
    assert stop.value.code == 1
    out, err = capsys.readouterr()
    assert json.loads(out) == {"episodes": 16, "results": {"secondary": {"pid": 0.1}}}
    assert f"cannot write {tmp_path / 'floor.json'}: No space left on device" in err
    assert "the report is the JSON printed above" in err and "Traceback" not in err

    def broken(path, text):  # not the disk's fault: the traceback stays
        raise ValueError("a bug")

    monkeypatch.setattr(report, "write_text_atomic", broken)
    with pytest.raises(ValueError, match="a bug"):
        write_results("floor", 16, {"secondary": {"pid": 0.1}}, tmp_path)
    assert capsys.readouterr().out == ""
