"""tune_ppo.py: the PPO hyperparameter search (tiny budgets, as the train.py smoke tests)."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from conftest import call_main

import agents.tune
import train
import tune_ppo
from agents.ppo import load_hyperparams

ROOT = Path(__file__).resolve().parent.parent
TINY_SPACE = {
    "n_envs": [2, 4],
    "n_steps": [64],
    "batch_size": [64, 128],
    "n_epochs": [2],
    "gamma": [0.98, 0.99],
    "gae_lambda": [0.95],
    "clip_range": [0.2],
    "net_arch": ["8x8", "16x16"],
}


@pytest.fixture
def short_config(tmp_path):
    path = tmp_path / "short.yml"
    path.write_text(
        yaml.safe_dump(
            {
                "default": {
                    "n_envs": 2,
                    "n_steps": 64,
                    "batch_size": 64,
                    "n_epochs": 2,
                    "policy_kwargs": {"net_arch": [16, 16], "log_std_init": -1.0},
                    "env": {"episode_seconds": 1.0, "track": "mixed"},
                }
            }
        )
    )
    return path


def test_every_sample_of_the_search_space_is_a_valid_ppo_configuration(tmp_path):
    base = load_hyperparams("secondary", "ideal")
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(60):
        trial = study.ask()
        hp = tune_ppo.suggest(trial, base)
        path = tmp_path / "trial.yml"
        path.write_text(tune_ppo.config_file("secondary", "ideal", hp))
        assert load_hyperparams("secondary", "ideal", path) == hp  # train.py takes it as is
        rollout = hp["n_steps"] * hp["n_envs"]
        assert hp["batch_size"] <= rollout and rollout % hp["batch_size"] == 0  # no SB3 warning
        assert hp["normalize"]["gamma"] == hp["gamma"]
        low, high = tune_ppo.LEARNING_RATE
        assert low <= hp["learning_rate"] <= high
        study.tell(trial, 0.0)
    assert base == load_hyperparams("secondary", "ideal")  # the case's own stays untouched


def test_a_pruned_trial_stops_training_at_that_validation(tmp_path, short_config):
    seen = []

    def stop_at_first(steps, mean_return):
        seen.append((steps, mean_return))
        return False

    argv = [
        "--placement", "secondary", "--out", str(tmp_path / "run"),
        "--config", str(short_config), "--timesteps", "1024", "--n-envs", "4",
        "--eval-episodes", "2", "--evaluations", "4", "--no-progress",
    ]  # fmt: skip
    run = train.main(argv, on_evaluation=stop_at_first)
    ev = np.load(run / "evaluations.npz")
    assert len(seen) == 1 and len(ev["timesteps"]) == 1
    assert seen[0][0] == ev["timesteps"][0] == 256  # one rollout of 4 x 64, not 1024
    assert seen[0][1] == pytest.approx(np.mean(ev["results"][0]))
    assert (run / "model.zip").is_file() and (run / "best_model.zip").is_file()


@pytest.mark.parametrize("code", [130, 143])
def test_a_stopped_trial_ends_the_search_with_its_study_kept(tmp_path, monkeypatch, capsys, code):
    """train.py exits 130 after Ctrl-C and 143 after a SIGTERM, both with the trial's
    model saved. The search ends with that status, its trial marked failed and
    trials.csv written. A 143 used to escape Optuna, leaving the trial RUNNING."""

    def stopped(argv, on_evaluation=None):
        raise SystemExit(code)

    monkeypatch.setattr(train, "main", stopped)
    out = tmp_path / "search"
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out))
    assert res.returncode == code and "the study is kept. Continue with:" in res.stderr
    (study,) = optuna.get_all_study_summaries(f"sqlite:///{out / 'study.db'}")
    trials = optuna.load_study(study_name=study.study_name, storage=f"sqlite:///{out / 'study.db'}")
    assert [t.state for t in trials.trials] == [optuna.trial.TrialState.FAIL]
    assert (out / "trials.csv").is_file()


def test_a_trial_folder_of_a_killed_trial_is_left_as_it_was(tmp_path, monkeypatch, capsys):
    """A study begun afresh where a killed trial left its config and checkpoints (no
    model.zip): the new trial trains beside it, not into it (which train.py refuses)."""
    outs = []

    def stopped(argv, on_evaluation=None):
        outs.append(Path(argv[argv.index("--out") + 1]))
        raise SystemExit(130)

    monkeypatch.setattr(train, "main", stopped)
    out = tmp_path / "search"
    (out / "trial-000" / "checkpoints").mkdir(parents=True)
    (out / "trial-000" / "config.yaml").write_text("a killed trial's\n")
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out))
    assert res.returncode == 130 and outs == [out / "trial-000-2"]
    assert (out / "trial-000" / "config.yaml").read_text() == "a killed trial's\n"
    assert not (out / "trial-000" / "trial.yml").exists()


def test_a_sigterm_between_trainings_ends_the_search_with_its_study_kept(tmp_path):
    """A SIGTERM outside a trial's train.py (which takes it itself): the search ends
    with 143, the trial marked failed and trials.csv written. Before, it ended Python
    at once, leaving the trial RUNNING and no trials.csv."""
    out = tmp_path / "search"
    fake_train = (
        "import os, signal, time\n"
        "def stopped(argv, on_evaluation=None):\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(10)\n"
        "train.main = stopped\n"
    )
    res, study = search_in_a_process(out, fake_train)
    assert res.returncode == 143, res.stderr
    assert "the study is kept. Continue with:" in res.stderr
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL]
    assert (out / "trials.csv").is_file()


def search_in_a_process(
    out: Path, fake_train: str
) -> tuple[subprocess.CompletedProcess, optuna.Study]:
    """tune_ppo.py's search into ``out`` in a process of its own, with ``train.main``
    replaced by ``fake_train`` (code run after ``import agents.tune, train, tune_ppo``),
    and the study it leaves."""
    code = (
        "import agents.tune, train, tune_ppo\n"
        + fake_train
        + f"tune_ppo.main(['--placement', 'secondary', '--out', {str(out)!r}])\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    storage = f"sqlite:///{out / 'study.db'}"
    (summary,) = optuna.get_all_study_summaries(storage)
    return res, optuna.load_study(study_name=summary.study_name, storage=storage)


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
@pytest.mark.parametrize("told_by", ["its process gone", "its heartbeat stopped"])
def test_a_killed_trial_is_failed_and_its_parameters_tried_again_when_the_search_goes_on(
    tmp_path, monkeypatch, capsys, told_by
):
    """A search killed in a trial (kill -9, the machine restarted, the study's disk full)
    left the trial RUNNING for ever and its parameters untried. Going on marks it failed
    and trains its parameters again, without its scores: at once when its process, on
    this machine, is gone; else once its heartbeat is older than the grace."""
    out = tmp_path / "search"
    fake_train = (
        "import os, numpy as np\n"
        "agents.tune.HEARTBEAT_SECONDS = agents.tune.GRACE_SECONDS = 1\n"
        "def killed(argv, on_evaluation=None):\n"
        "    run = argv[argv.index('--out') + 1]\n"
        "    np.savez(run + '/evaluations.npz', timesteps=[256], results=[[-7.0]],\n"
        "             weighted_rms_accel=[[0.5]])\n"
        "    on_evaluation(256, -7.0)\n"
        "    os._exit(9)\n"
        "train.main = killed\n"
    )
    res, study = search_in_a_process(out, fake_train)
    assert res.returncode == 9, res.stderr
    (dead,) = study.trials
    assert dead.state == optuna.trial.TrialState.RUNNING
    assert dead.user_attrs["validation_return"] == -7.0

    if told_by == "its heartbeat stopped":  # as for a search on another machine
        monkeypatch.setattr(agents.tune, "process_gone", lambda pid: False)
        monkeypatch.setattr(agents.tune, "HEARTBEAT_SECONDS", 1)
        monkeypatch.setattr(agents.tune, "GRACE_SECONDS", 1)
        time.sleep(2.5)  # the dead trial's last beat, older than the grace
    trained = []

    def stopped(argv, on_evaluation=None):
        trained.append(yaml.safe_load(Path(argv[argv.index("--config") + 1]).read_text()))
        raise SystemExit(130)

    monkeypatch.setattr(train, "main", stopped)
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out))
    assert res.returncode == 130
    storage = f"sqlite:///{out / 'study.db'}"
    first, retry = optuna.load_study(study_name=study.study_name, storage=storage).trials
    assert first.state == optuna.trial.TrialState.FAIL
    assert retry.params == first.params and retry.user_attrs["own_settings"]
    assert optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(retry) == 0
    assert trained == [yaml.safe_load((out / "trial-000" / "trial.yml").read_text())]
    assert retry.user_attrs["validation_return"] is None  # not the dead trial's -7
    row = next(r for r in (out / "trials.csv").read_text().splitlines() if r.startswith("1,"))
    assert row.split(",")[1:5] == ["FAIL", "", "", ""]


def validated_once(argv, on_evaluation=None):
    """A train.py of no training: one validation of return -5 and a_w 0.4 in its run."""
    run = Path(argv[argv.index("--out") + 1])
    np.savez(run / "evaluations.npz", timesteps=[256], results=[[-5.0]], weighted_rms_accel=[[0.4]])
    on_evaluation(256, -5.0)
    return run


def test_a_trial_another_worker_finished_first_does_not_end_the_search(
    tmp_path, monkeypatch, capsys
):
    """Two workers starting together can both take the queued trial of the case's own
    settings (SQLite locks no rows). The second to finish cannot record it, and the
    error ended that worker; now it goes on to the study's --trials."""
    out = tmp_path / "search"
    storage = f"sqlite:///{out / 'study.db'}"
    finished_elsewhere = []

    def trained(argv, on_evaluation=None):
        run = validated_once(argv, on_evaluation)
        if not finished_elsewhere:  # the other worker, on the same trial, finishes first
            (summary,) = optuna.get_all_study_summaries(storage)
            other = optuna.load_study(study_name=summary.study_name, storage=storage)
            (running,) = other.get_trials(states=(optuna.trial.TrialState.RUNNING,))
            other.tell(running.number, -5.0)
            finished_elsewhere.append(running.number)
        return run

    monkeypatch.setattr(train, "main", trained)
    res = call_main(
        capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out), "--trials", "2"
    )
    assert res.returncode == 0, res.stderr
    (summary,) = optuna.get_all_study_summaries(storage)
    study = optuna.load_study(study_name=summary.study_name, storage=storage)
    assert finished_elsewhere == [0]
    assert [t.state.name for t in study.trials] == ["COMPLETE", "COMPLETE"]
    assert (out / "best.yml").is_file()


def test_a_heartbeat_the_full_disk_cannot_record_is_one_line(tmp_path, monkeypatch, capsys):
    """The heartbeat thread's write to a study on a full disk: a warning line, where
    the thread's traceback was printed (the trial goes on, and says the rest itself)."""
    import sqlite3

    def full(self, trial_id):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(optuna.storages.RDBStorage, "record_heartbeat", full)
    monkeypatch.setattr(train, "main", validated_once)
    out = tmp_path / "search"
    res = call_main(
        capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out), "--trials", "1"
    )
    assert res.returncode == 0 and "Traceback" not in res.stderr
    assert (
        "tune_ppo.py: warning: cannot record the running trial's heartbeat in "
        f"sqlite:///{out / 'study.db'}: No space left on device (SQLite: database or disk "
        "is full)"
    ) in res.stderr


def test_a_worker_starts_no_trial_when_another_s_running_one_fills_the_study(
    tmp_path, monkeypatch, capsys
):
    """Two workers, --trials 2: when this one's trial ends while the other's is running,
    the study is full. It started a third trial of minutes (two workers of 4 trials
    made 5)."""
    out = tmp_path / "search"
    storage = f"sqlite:///{out / 'study.db'}"
    trained = []

    def training(argv, on_evaluation=None):
        if not trained:  # meanwhile, the other worker starts a trial of its own
            (summary,) = optuna.get_all_study_summaries(storage)
            optuna.load_study(study_name=summary.study_name, storage=storage).ask()
        trained.append(argv)
        return validated_once(argv, on_evaluation)

    monkeypatch.setattr(train, "main", training)
    res = call_main(
        capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out), "--trials", "2"
    )
    assert res.returncode == 0, res.stderr
    assert len(trained) == 1
    study = optuna.load_study(
        study_name=optuna.get_all_study_summaries(storage)[0].study_name, storage=storage
    )
    assert [t.state.name for t in study.trials] == ["COMPLETE", "RUNNING"]


def test_a_search_writes_a_config_train_py_takes_and_continues_its_study(
    tmp_path, short_config, monkeypatch, capsys
):
    monkeypatch.setattr(tune_ppo, "CHOICES", TINY_SPACE)
    out = tmp_path / "search"
    argv = [
        "--placement", "secondary", "--trials", "4", "--timesteps", "512",
        "--config", str(short_config), "--out", str(out), "--evaluations", "2", "--threads", "1",
    ]  # fmt: skip
    result = tune_ppo.main(argv)
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 1 + 4
    # Trial 0 ran the case's own settings, as they resolve for train.py
    own = yaml.safe_load((out / "trial-000" / "trial.yml").read_text())["secondary-ideal"]
    assert own == load_hyperparams("secondary", "ideal", short_config)
    own_row = next(r.split(",") for r in rows[1:] if r.startswith("0,"))
    assert own_row[6] == "yes"
    assert result["own_settings"]["validation_return"] == pytest.approx(float(own_row[2]), 1e-5)
    best_run = Path(rows[1].split(",")[5])
    assert rows[1].split(",")[0] == str(result["best_trial"])
    # The best trial's value is its run's best validation return (the model train.py keeps)
    ev = np.load(best_run / "evaluations.npz")
    assert result["best_validation_return"] == pytest.approx(np.max(np.mean(ev["results"], 1)))
    # best.yml is a --config file: train.py resolves the best trial's settings from it
    args = train.parse_args(
        ["--placement", "secondary", "--config", str(out / "best.yml"), "--seed", "0"]
    )
    config = train.resolve(args, "test")
    params = result["params"]
    assert config["n_envs"] == params["n_envs"]
    assert config["hyperparams"]["learning_rate"] == params["learning_rate"]
    assert config["hyperparams"]["policy_kwargs"]["net_arch"] == [
        int(w) for w in params["net_arch"].split("x")
    ]
    assert config["timesteps"] == load_hyperparams("secondary", "ideal", short_config).get(
        "n_timesteps", 2_000_000
    )  # the case's full budget, not the trial's
    # The same command again: the study is complete, nothing more is trained
    capsys.readouterr()
    again = tune_ppo.main(argv)
    assert again["trials"] == 4 and again["best_trial"] == result["best_trial"]
    said = capsys.readouterr()
    assert "trained" not in said.out
    assert (  # said, not silent as if a search ran
        f"tune_ppo.py: note: study {again['study']!r} has 4 trials of the 4 asked (--trials) "
        "already: none run; a larger --trials searches on"
    ) in said.err
    assert "outside the search space" not in said.err


def test_own_settings_outside_the_search_space_are_said_not_to_be_a_trial(
    tmp_path, short_config, capsys
):
    """The docstring's promise, the case's own settings as the first trial, cannot hold
    for settings the space lacks (short_config's 2 envs of 64 steps): said, naming them."""
    argv = [
        "--placement", "secondary", "--trials", "1", "--timesteps", "64",
        "--config", str(short_config), "--out", str(tmp_path / "s"), "--evaluations", "1",
        "--threads", "1",
    ]  # fmt: skip
    result = tune_ppo.main(argv)
    err = capsys.readouterr().err
    assert result["own_settings"] is None
    assert (
        "tune_ppo.py: note: the case's own settings (n_envs=2, n_steps=64, batch_size=64, "
        "n_epochs=2, net_arch='16x16') lie outside the search space, so no trial runs them"
    ) in err


def test_the_a_w_objective_keeps_the_trial_whose_kept_model_rides_smoothest(
    tmp_path, short_config, monkeypatch, capsys
):
    """The a_w objective; and a speed likely meant in km/h, in the file the search starts
    from, is said once for the search, not once by each trial's train.py."""
    monkeypatch.setattr(tune_ppo, "CHOICES", TINY_SPACE)
    fast = yaml.safe_load(short_config.read_text())
    fast["default"]["env"] |= {"track": "random", "speed": 75.0}
    short_config.write_text(yaml.safe_dump(fast))
    out = tmp_path / "search"
    argv = [
        "--placement", "secondary", "--trials", "3", "--timesteps", "512",
        "--config", str(short_config), "--out", str(out), "--evaluations", "2",
        "--threads", "1", "--objective", "a_w",
    ]  # fmt: skip
    result = tune_ppo.main(argv)
    err = capsys.readouterr().err
    said = "speed 75 m/s is 270 km/h, above any ICF coach's 160 km/h"
    assert err.count(said) == 1 and f"tune_ppo.py: warning: {said}" in err
    a_w = {}
    for run in sorted(out.glob("trial-*")):
        ev = np.load(run / "evaluations.npz")
        kept = int(np.argmax(np.mean(ev["results"], axis=1)))  # the model train.py keeps
        a_w[run.name] = float(np.mean(ev["weighted_rms_accel"][kept]))
    best = min(a_w, key=a_w.__getitem__)
    assert result["best_validation_a_w"] == pytest.approx(a_w[best])
    assert f"trial-{result['best_trial']:03d}" == best
    assert "objective: a_w" in (out / "best.yml").read_text()


def test_a_worker_joining_a_study_does_not_repeat_the_first_ones_samples(
    tmp_path, short_config, monkeypatch
):
    monkeypatch.setattr(tune_ppo, "CHOICES", TINY_SPACE)
    argv = [
        "--placement", "secondary", "--timesteps", "256", "--config", str(short_config),
        "--out", str(tmp_path / "search"), "--evaluations", "1", "--threads", "1",
    ]  # fmt: skip
    tune_ppo.main([*argv, "--trials", "2"])  # trial 0: the own settings; trial 1: sampled
    tune_ppo.main([*argv, "--trials", "3"])  # joins the study, as a second worker would
    study = optuna.load_study(study_name=None, storage=f"sqlite:///{tmp_path / 'search/study.db'}")
    rates = [t.params["learning_rate"] for t in sorted(study.trials, key=lambda t: t.number)]
    assert len(rates) == 3 and rates[2] != rates[1]


def test_bad_arguments_exit_with_a_usage_message(tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({"default": {"learning_rat": 1e-4}}))
    proc = subprocess.run(  # a real process: a usage message, no traceback
        [sys.executable, "tune_ppo.py", "--placement", "secondary", "--config", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "learning_rat" in proc.stderr, proc.stderr
    assert "('learning_rat': did you mean 'learning_rate'?)" in proc.stderr
    assert "usage:" in proc.stderr and "Traceback" not in proc.stderr
    for argv in (
        ["--placement", "secondary", "--trials", "0"],
        ["--placement", "roof"],
        ["--placement", "secondary", "--seed", "-1"],  # was Optuna's traceback
    ):
        res = call_main(capsys, tune_ppo.main, *argv)
        assert res.returncode == 2 and "usage:" in res.stderr, res.stderr
    bad.write_text("default: {env: {sensor_noise: {coach_acc: 0.1}}}\n")  # the env it gives
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--config", str(bad))
    assert res.returncode == 2 and "unknown or unmeasured entries ['coach_acc']" in res.stderr
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(bad))
    assert res.returncode == 2 and "is a file, not a folder" in res.stderr  # a file: kept
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(bad / "x"))
    assert res.returncode == 2 and "cannot make a folder there (Not a directory)" in res.stderr
    bad.write_text("default: {env: {placement: both}}\n")  # would be overridden unseen
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--config", str(bad))
    assert res.returncode == 2 and "its env sets placement='both'" in res.stderr
    out = tmp_path / "search"  # a storage that cannot be opened: no folder made for it
    argv = ["--placement", "secondary", "--out", str(out), "--storage", "study.db"]
    res = call_main(capsys, tune_ppo.main, *argv)
    assert res.returncode == 2 and not out.exists(), res.stderr
    assert "tune_ppo.py: error: cannot open Optuna storage 'study.db'" in res.stderr
    assert "for a file, sqlite:///study.db" in res.stderr


def test_a_full_disk_ends_the_search_with_one_line_and_the_study_goes_on(
    tmp_path, monkeypatch, capsys
):
    """A trial's train.py stopped by a full disk (its own line said so): the search ends
    with status 1, the trial marked failed, and says how to go on; before, train.py's
    exit escaped Optuna, leaving the trial RUNNING. The study's own SQLite file full
    (SQLite's error in SQLAlchemy's and Optuna's): the same line, not a traceback."""
    import sqlite3

    from agents.cli import DiskFailure

    def disk_full(argv, on_evaluation=None):
        raise DiskFailure(1)

    monkeypatch.setattr(train, "main", disk_full)
    out = tmp_path / "search"
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out))
    storage = f"sqlite:///{out / 'study.db'}"
    assert res.returncode == 1 and "interrupted" not in res.stderr
    kept = f"tune_ppo.py: the study is kept in {storage}: once there is room, continue with:\n"
    assert kept in res.stderr
    assert "  python tune_ppo.py --placement secondary --out" in res.stderr
    (study,) = optuna.get_all_study_summaries(storage)
    trials = optuna.load_study(study_name=study.study_name, storage=storage)
    assert [t.state for t in trials.trials] == [optuna.trial.TrialState.FAIL]

    full = sqlite3.connect(tmp_path / "full.db")  # a real SQLITE_FULL: one page at most
    full.execute("PRAGMA max_page_count = 1")
    with pytest.raises(sqlite3.OperationalError, match="database or disk is full") as caught:
        full.execute("CREATE TABLE t (x)")
        full.executemany("INSERT INTO t VALUES (?)", [("x" * 500,)] * 100)

    def storage_full(self, *args, **kwargs):
        try:
            raise RuntimeError("(sqlite3.OperationalError) database or disk is full") from (
                caught.value
            )
        except RuntimeError:
            raise AssertionError("Should not reach.")  # noqa: B904 (as Optuna's)

    monkeypatch.setattr(optuna.study.Study, "optimize", storage_full)
    res = call_main(capsys, tune_ppo.main, "--placement", "secondary", "--out", str(out))
    assert (
        res.returncode == 1
        and (
            f"tune_ppo.py: error: cannot write {out}: No space left on device (SQLite: database "
            f"or disk is full); the study is kept in {storage}: once there is room, continue"
        )
        in res.stderr
    )
