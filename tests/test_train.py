import contextlib
import functools
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from conftest import assert_acts_as_sb3, call_main, read_only_tempfile

import rail_env  # noqa: F401
import train
from agents.ppo import PPOAgent, load_hyperparams
from agents.rollout import run_episodes

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    "--timesteps",
    "1024",
    "--n-envs",
    "4",
    "--eval-episodes",
    "2",
    "--evaluations",
    "1",
    "--no-progress",
]
SHORT_ENV = "short.yml"


@pytest.fixture
def short_config(tmp_path):
    """Tiny PPO and 1-s episodes, so a smoke run takes seconds (as SB3's own tests do)."""
    path = tmp_path / SHORT_ENV
    path.write_text(
        yaml.safe_dump(
            {
                "default": {
                    "n_steps": 64,
                    "batch_size": 64,
                    "n_epochs": 2,
                    "normalize": {"norm_obs": True, "norm_reward": True},
                    "policy_kwargs": {"net_arch": [16, 16]},
                    "env": {"episode_seconds": 1.0, "track": "mixed"},
                },
            }
        )
    )
    return path


def train_tiny(out, config, *extra, placement="secondary"):
    """A tiny training run into ``out`` (the smoke tests' budget)."""
    return train.main(
        ["--placement", placement, "--out", str(out), "--config", str(config), *TINY, *extra]
    )


@pytest.mark.parametrize("placement", ["secondary", "primary", "both"])
def test_smoke_train_save_reload_predict(tmp_path, short_config, placement):
    run = train_tiny(tmp_path / "run", short_config, placement=placement)
    for name in (
        "model.zip",
        "best_model.zip",
        "vecnormalize.pkl",
        "best_vecnormalize.pkl",
        "config.yaml",
        "command.txt",
        "learning_curve.png",
        "evaluations.npz",
        "monitor.csv",
    ):
        assert (run / name).is_file(), name
    assert list((run / "tb").iterdir())
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["env"]["placement"] == placement and config["timesteps"] == 1024
    assert (run / "command.txt").read_text().startswith("python train.py --placement")
    env = gym.make("QuarterBogie-v0", **config["env"])
    agent = PPOAgent.load(run, env=env)
    obs, _ = env.reset(seed=1)
    action, _ = agent.predict(obs)
    assert action.shape == env.action_space.shape
    assert np.all(np.abs(action) <= 1)
    width = env.observation_space.shape[0]
    for bad, message in (
        (obs[:5], f"expects observations of {width} entries"),  # was NumPy's broadcast error
        (np.full(width, np.nan), r"observation row\(s\) \[0\] are not finite"),
    ):
        with pytest.raises(ValueError, match=message):
            agent.predict(bad)


def test_a_load_while_a_training_saves_reads_one_pair(tmp_path, short_config):
    """PPOAgent.load waits while a training renames a model and its statistics into
    place, and a save waits while a load reads them (before, a load during a training
    could read the model of one save and the statistics of the next)."""
    import threading

    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.ppo import save_model_and_stats
    from rail_env.files import folder_locked

    run = train_tiny(tmp_path / "run", short_config)
    loaded: list[PPOAgent] = []
    with folder_locked(run):  # a training's save, between its two renames
        reader = threading.Thread(target=lambda: loaded.append(PPOAgent.load(run)))
        reader.start()
        reader.join(1.0)
        assert reader.is_alive() and not loaded  # it waits for the pair
    reader.join(60)
    assert loaded
    agent = loaded[0]
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("QuarterBogie-v0")]))
    before = {
        name: (run / name).read_bytes() for name in ("best_model.zip", "best_vecnormalize.pkl")
    }
    with folder_locked(run):  # a load, reading the pair
        writer = threading.Thread(
            target=save_model_and_stats, args=(agent.model, venv, run / "best_model.zip")
        )
        writer.start()
        writer.join(1.0)
        assert writer.is_alive()  # it waits to rename
        assert {name: (run / name).read_bytes() for name in before} == before
    writer.join(60)
    assert not writer.is_alive()
    assert (run / "best_vecnormalize.pkl").read_bytes() != before["best_vecnormalize.pkl"]


def test_statistics_that_are_not_the_models_are_refused(tmp_path, short_config):
    """Damaged statistics, or another run's (another observation size), raise ValueError
    naming the file, not an error from inside NumPy or pickle at the first prediction."""
    run = train_tiny(tmp_path / "run", short_config)
    stats = run / "best_vecnormalize.pkl"
    good = stats.read_bytes()
    size = pickle.loads(good).obs_rms.mean.shape[0]
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    both = VecNormalize(DummyVecEnv([lambda: gym.make("QuarterBogie-v0", placement="both")]))
    both.save(tmp_path / "both.pkl")  # a `both` run's statistics: one more force observed
    for content, message in (
        ((tmp_path / "both.pkl").read_bytes(), rf"of shape \({size + 1},\), but .* \({size},\)"),
        (good[: len(good) // 2], "not readable normalisation statistics"),
        (b"garbage\n", "not readable normalisation statistics"),  # a ValueError in pickle
        (b"", "not readable normalisation statistics"),
        (pickle.dumps({"mean": 0.0}), "not a VecNormalize's statistics"),
    ):
        stats.write_bytes(content)
        with pytest.raises(ValueError, match=f"best_vecnormalize.pkl: .*{message}"):
            PPOAgent.load(run)
    stats.write_bytes(good)
    assert PPOAgent.load(run).mean.shape == (size,)


def test_a_run_that_normalised_rewards_alone_loads_and_acts_on_raw_observations(
    tmp_path, short_config
):
    """``normalize: {norm_obs: false}`` (rewards alone): its statistics hold no observation
    statistics, which SB3's VecNormalize, unpickled without its env, answered with a
    RecursionError in PPOAgent.load (and evaluate.py). It loads, and its policy acts on
    the raw observations, as SB3's own model does on them; and a resume goes on."""
    config = yaml.safe_load(short_config.read_text())
    config["default"]["normalize"] = {"norm_obs": False, "norm_reward": True, "gamma": 0.99}
    path = tmp_path / "rewards.yml"
    path.write_text(yaml.safe_dump(config))
    run = train_tiny(tmp_path / "run", path)
    assert pickle.loads((run / "best_vecnormalize.pkl").read_bytes()).norm_obs is False
    agent = PPOAgent.load(run)
    assert agent.mean is None and agent.var is None
    from stable_baselines3 import PPO

    sb3 = PPO.load(run / "best_model.zip", device="cpu")
    env = gym.make("QuarterBogie-v0", **agent.env_kwargs)
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        action, _ = agent.predict(obs)
        expected, _ = sb3.predict(obs, deterministic=True)
        np.testing.assert_array_equal(action, np.clip(expected, -1, 1))
        obs, *_ = env.step(action)
    assert np.abs(obs).max() > 0  # a ride, not the start's rest
    again = train.main(["--resume", str(run), "--timesteps", "2048", "--no-progress"])
    assert yaml.safe_load((again / "config.yaml").read_text())["timesteps"] == 2048


def test_an_sb3_model_of_one_s_own_acts_through_its_vecnormalize(tmp_path):
    """A model trained by a user's own SB3 code under VecNormalize: PPOAgent.from_model with
    its saved statistics acts as SB3 does through VecNormalize.load's normalize_obs; runs
    beside the baselines; and statistics or env arguments of another env are refused."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rail_env.envs import QuarterBogieSB3VecEnv

    kw = {"placement": "secondary", "track": "random", "episode_seconds": 1.0}
    venv = VecNormalize(QuarterBogieSB3VecEnv(2, seed=5, **kw))
    mine = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    mine.set_logger(Logger(folder=None, output_formats=[]))  # no /tmp/SB3-<time> folder
    mine.learn(256).save(tmp_path / "mine.zip")
    venv.save(tmp_path / "mine.pkl")
    model = PPO.load(tmp_path / "mine.zip", device="cpu")
    agent = PPOAgent.from_model(model, kw, tmp_path / "mine.pkl")
    obs = assert_acts_as_sb3(agent, model, tmp_path / "mine.pkl", kw)
    assert agent.files == (None, tmp_path / "mine.pkl")
    raw = PPOAgent.from_model(model, kw)  # no statistics: the raw observations
    assert raw.mean is None and not np.allclose(raw.predict(obs)[0], agent.predict(obs)[0])
    episodes = run_episodes(agent, kw, [0, 1], dense=False)
    assert np.all(np.isfinite(episodes.weighted_rms_accel()))
    both = VecNormalize(DummyVecEnv([lambda: gym.make("QuarterBogie-v0", placement="both")]))
    for normalization, env_kwargs, message in (
        (both, kw, r"the VecNormalize given: statistics of observations of shape \(18,\)"),
        (None, {**kw, "placement": "both"}, r"observation space has shape \(17,\)"),
        (None, {**kw, "observation": "full"}, "give the env arguments the policy was trained on"),
    ):
        with pytest.raises(ValueError, match=message):
            PPOAgent.from_model(model, env_kwargs, normalization)
    with pytest.raises(TypeError, match="not an SB3 model: a dict"):
        PPOAgent.from_model({}, kw)
    with pytest.raises(ValueError, match=r"this PPO policy was trained for placement"):
        agent.check_env(gym.make("QuarterBogie-v0", placement="primary"))


def test_a_recurrent_policy_keeps_its_state_between_calls_that_pass_none():
    """run_episodes passes no state: a recurrent policy (RecurrentPPO's LSTM; here a model
    whose state counts its calls since an episode start, as SB3's recurrent predict
    resets it) gets back the state its last call returned, for a batch of that size."""
    from gymnasium import spaces

    class Counting:
        observation_space = spaces.Box(-np.inf, np.inf, (17,), np.float32)
        action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            count = np.zeros(len(obs)) if state is None else state.copy()
            if episode_start is not None:
                count[np.asarray(episode_start, bool)] = 0.0
            count += 1
            return (count[:, None] / 100).astype(np.float32), count

    agent = PPOAgent.from_model(Counting(), {"placement": "secondary"})
    with pytest.raises(ValueError, match=r"this Counting policy \(secondary/ideal/sensors\)"):
        agent.predict(np.zeros(5, np.float32))  # messages name the model's class
    obs = np.zeros((3, 17), np.float32)
    for expected in (1, 2, 3):
        np.testing.assert_allclose(agent.predict(obs)[0], expected / 100)
    start = np.array([False, True, False])
    np.testing.assert_allclose(agent.predict(obs, episode_start=start)[0][:, 0], [0.04, 0.01, 0.04])
    np.testing.assert_allclose(agent.predict(obs[:2])[0], 0.01)  # another batch: afresh
    given = np.array([10.0, 20.0])
    np.testing.assert_allclose(agent.predict(obs[:2], state=given)[0][:, 0], [0.11, 0.21])


def test_training_with_sensor_noise_keeps_it_in_the_run(tmp_path, short_config, monkeypatch):
    """`--sensor-noise` is the training env's, kept in config.yaml (so evaluate.py and
    PPOAgent.load use it), named in the default run folder, and not changed on resume."""
    monkeypatch.chdir(tmp_path)
    run = train.main(
        ["--placement", "secondary", "--config", str(short_config), *TINY, "--sensor-noise", "0.05"]
    )
    assert run == Path("runs") / "ppo-secondary-ideal-noise0.05-s0"
    assert yaml.safe_load((run / "config.yaml").read_text())["env"]["sensor_noise"] == 0.05
    assert PPOAgent.load(run).config.sensor_noise == 0.05
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(run), "--sensor-noise", "0.1"])
    assert stop.value.code == 2


def test_training_for_sperling_s_weighting_keeps_it_in_the_run(tmp_path, short_config, monkeypatch):
    """`--weighting Sperling`: the reward's comfort term and the observed filter states
    are Sperling's B(f) (3 states, not Wk's 8); kept in config.yaml and the run's name,
    the validation's PID reference taken with it, and not changed on resume."""
    import json

    from agents.base import make_controller, observation_for

    monkeypatch.chdir(tmp_path)
    run = train.main(
        [
            "--placement",
            "secondary",
            "--config",
            str(short_config),
            *TINY,
            "--weighting",
            "Sperling",
        ]
    )
    assert run == Path("runs") / "ppo-secondary-ideal-sperling-s0"
    assert yaml.safe_load((run / "config.yaml").read_text())["env"]["weighting"] == "Sperling"
    agent = PPOAgent.load(run)
    wk_size = gym.make("QuarterBogie-v0").observation_space.shape[0]
    assert agent.config.weighting == "Sperling" and agent.mean.shape == (wk_size - 5,)
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    seeds = list(range(train.VALIDATION_SEED, train.VALIDATION_SEED + 2))  # TINY's 2
    for weighting in ("Sperling", "Wk"):
        kw = {"episode_seconds": 1.0, "track": "mixed", "weighting": weighting}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pid = make_controller("pid", gym.make("QuarterBogie-v0", **kw))
        elsewhere = [w for w in caught if "weighting 'Sperling' here, 'Wk' tuned" in str(w.message)]
        assert len(elsewhere) == (weighting == "Sperling")  # the shipped gains are Wk's
        ep = run_episodes(pid, {**kw, "observation": observation_for("pid")}, seeds, dense=False)
        a_w = np.mean(ep.weighted_rms_accel())
        if weighting == "Sperling":  # the validation's own comfort measure
            assert reference["weighted_rms_accel"] == pytest.approx(a_w, rel=1e-9)
        else:
            assert reference["weighted_rms_accel"] != pytest.approx(a_w, rel=1e-3)
    # the closing line says which a_w it gives: B(f)'s is not ISO's
    assert train.validation_summary(run).startswith("validation tracks: a_w (Sperling's B(f)) ")
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(run), "--weighting", "Wk"])
    assert stop.value.code == 2


def test_training_on_another_line_keeps_it_in_the_run(tmp_path, short_config, monkeypatch):
    """`--spectrum german-high --speed 40`: the training and validation tracks are that
    line's (the PID's validation a_w is its a_w on German-high at 40 m/s on those seeds,
    three times FRA 4's at 30), kept in config.yaml and the run's name, and not changed
    on resume."""
    import json

    from agents.base import make_controller, observation_for
    from agents.rollout import run_episodes

    monkeypatch.chdir(tmp_path)
    line = ["--track", "random", "--spectrum", "german-high", "--speed", "40"]
    run = train.main(["--placement", "secondary", "--config", str(short_config), *TINY, *line])
    assert run == Path("runs") / "ppo-secondary-ideal-german-high-v40-s0"
    env = yaml.safe_load((run / "config.yaml").read_text())["env"]
    assert (env["spectrum"], env["speed"]) == ("german-high", 40.0)
    assert PPOAgent.load(run).config.track_options.spectrum == "german-high"
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    pid = make_controller("pid", gym.make("QuarterBogie-v0"))
    seeds = list(range(train.VALIDATION_SEED, train.VALIDATION_SEED + 2))  # TINY's 2
    for spectrum, speed in (("german-high", 40.0), ("fra4", 30.0)):
        kw = {"track": "random", "spectrum": spectrum, "speed": speed, "episode_seconds": 1.0}
        ep = run_episodes(pid, {**kw, "observation": observation_for("pid")}, seeds, dense=False)
        a_w = np.mean(ep.weighted_rms_accel())
        if spectrum == "german-high":  # the validation's own tracks
            assert reference["weighted_rms_accel"] == pytest.approx(a_w, rel=1e-9)
        else:
            assert reference["weighted_rms_accel"] > 2 * a_w
    for flag in (["--speed", "30"], ["--spectrum", "fra4"]):
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(run), *flag])
        assert stop.value.code == 2


def test_a_speed_likely_in_km_h_is_said_once_and_not_as_the_pid_s(
    tmp_path, short_config, monkeypatch, capsys
):
    """--speed 75 (270 km/h) reaches the training, validation and PID reference envs: one
    ``train.py: warning:`` line says it, not a note of the PID reference (whose notes are
    about its gains), nor Python's lines naming dataclasses.py."""
    import json

    monkeypatch.chdir(tmp_path)
    line = ["--track", "random", "--speed", "75"]
    run = train.main(["--placement", "secondary", "--config", str(short_config), *TINY, *line])
    err = capsys.readouterr().err
    said = "speed 75 m/s is 270 km/h, above any ICF coach's 160 km/h"
    assert err.count(said) == 1 and f"train.py: warning: {said}" in err
    assert "dataclasses.py" not in err and "UserWarning" not in err
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    assert not any(said in note for note in reference["notes"])


def test_training_on_a_profile_starts_its_episodes_along_it(tmp_path, short_config, monkeypatch):
    """On a profile CSV each training and validation episode starts somewhere along it by
    default (its first 10 s alone would be a few hundred metres of it): the PID's
    validation a_w is its a_w from random starts on those seeds, not from the first
    sample. Kept in config.yaml, the run's name and on resume; a start can be given."""
    import json

    from agents.base import make_controller, observation_for
    from agents.rollout import run_episodes

    shutil.copy(ROOT / "examples" / "fra4_synthetic_section.csv", tmp_path / "section.csv")
    monkeypatch.chdir(tmp_path)
    track = ["--track", "section.csv"]
    run = train.main(["--placement", "secondary", "--config", str(short_config), *TINY, *track])
    assert run == Path("runs") / "ppo-secondary-ideal-section-s0"
    assert yaml.safe_load((run / "config.yaml").read_text())["env"]["profile_start"] == "random"
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    pid = make_controller("pid", gym.make("QuarterBogie-v0"))
    seeds = list(range(train.VALIDATION_SEED, train.VALIDATION_SEED + 2))  # TINY's 2
    a_w = {}
    for start in ("random", 0.0):
        kw = {"track": str(tmp_path / "section.csv"), "profile_start": start}
        kw |= {"episode_seconds": 1.0, "observation": observation_for("pid")}
        a_w[start] = np.mean(run_episodes(pid, kw, seeds, dense=False).weighted_rms_accel())
    assert reference["weighted_rms_accel"] == pytest.approx(a_w["random"], rel=1e-9)
    assert reference["weighted_rms_accel"] != pytest.approx(a_w[0.0], rel=1e-3)
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(run), "--profile-start", "0"])
    assert stop.value.code == 2
    fixed = ["--profile-start", "120", "--out", "fixed"]
    given = train.main(
        ["--placement", "secondary", "--config", str(short_config), *TINY, *track, *fixed]
    )
    assert PPOAgent.load(given).config.track_options.profile_start == 120.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--track", "mixed", "--speed", "40"], "--speed has no effect on 'mixed' training"),
        (
            ["--track", "step", "--spectrum", "fra6", "--speed", "40"],
            "--spectrum and --speed have no effect on 'step' training tracks",
        ),
        (["--track", "bump", "--spectrum", "fra6"], "--spectrum has no effect on 'bump'"),
        (["--profile-start", "10"], "--profile-start has no effect on 'random' training"),
        (["--profile-start", "-5"], "--profile-start: must be a distance >= 0 m"),
    ],
)
def test_a_line_flag_that_sets_nothing_is_a_usage_error(tmp_path, capsys, args, message):
    res = call_main(
        capsys, train.main, "--placement", "secondary", *args, "--out", str(tmp_path / "r")
    )
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "r").exists()


def first_actions(run):
    agent = PPOAgent.load(run, best=False)
    env = gym.make("QuarterBogie-v0", **agent.env_kwargs)
    obs, _ = env.reset(seed=3)
    out = []
    for _ in range(5):
        a, _ = agent.predict(obs)
        out.append(a)
        obs, *_ = env.step(a)
    return np.array(out)


def test_same_seed_same_policy(tmp_path, short_config):
    runs = [train_tiny(tmp_path / f"r{i}", short_config, "--seed", "7") for i in range(2)]
    np.testing.assert_array_equal(first_actions(runs[0]), first_actions(runs[1]))
    other = train_tiny(tmp_path / "r3", short_config, "--seed", "8")
    assert not np.array_equal(first_actions(runs[0]), first_actions(other))


def test_a_training_leaves_no_file_open(tmp_path, short_config):
    """train.main in a process that goes on (tune_ppo.py's trials) closes monitor.csv:
    before, the file stayed open until the garbage collector found it."""
    run = train_tiny(tmp_path / "run", short_config)
    fds = Path("/proc/self/fd")
    if not fds.is_dir():
        pytest.skip("needs /proc to list this process's open files")
    opened = []
    for fd in fds.iterdir():
        with contextlib.suppress(OSError):
            opened.append(os.readlink(fd))
    assert not [path for path in opened if path.startswith(str(run))]


def test_resume_continues_the_step_count(tmp_path, short_config):
    run = train_tiny(tmp_path / "run", short_config)
    from stable_baselines3 import PPO

    assert PPO.load(run / "model.zip").num_timesteps == 1024
    before = np.load(run / "evaluations.npz")["timesteps"].tolist()
    episodes_before = (run / "monitor.csv").read_text().splitlines()
    # the first command's own flags again: the run's values, so they change nothing
    same = ["--placement", "secondary", "--seed", "0", "--out", str(run)]
    train.main(["--resume", str(run), "--timesteps", "4096", "--no-progress", *same])
    episodes_after = (run / "monitor.csv").read_text().splitlines()
    assert episodes_after[: len(episodes_before)] == episodes_before  # appended, not restarted
    assert len(episodes_after) > len(episodes_before)
    assert PPO.load(run / "model.zip").num_timesteps == 4096
    ev = np.load(run / "evaluations.npz")
    after = ev["timesteps"].tolist()
    assert after[: len(before)] == before and len(after) > len(before)  # history kept
    assert ev["weighted_rms_accel"].shape == (len(after), 2)
    assert "--resume" in (run / "command.txt").read_text()
    # Each training session's code: git's own HEAD of this checkout, and the libraries'
    sessions = yaml.safe_load((run / "provenance.yaml").read_text())
    assert [s["command"].split()[2] for s in sessions] == ["--placement", "--resume"]
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    )
    if head.returncode == 0:  # a checkout (CI's clone is one)
        assert {s["git_commit"] for s in sessions} == {head.stdout.strip()}
    import stable_baselines3

    assert sessions[1]["packages"]["stable-baselines3"] == stable_baselines3.__version__


def test_a_killed_run_resumes_from_its_newest_checkpoint(tmp_path, short_config, capsys):
    """A run killed before it could save (SIGKILL, the out-of-memory killer, a time
    limit) has checkpoints but no model.zip: --resume goes on from the newest."""
    from stable_baselines3 import PPO

    run = train_tiny(tmp_path / "run", short_config)
    points = run / "checkpoints"
    assert sorted(p.name for p in points.glob("ppo_*_steps.zip")) == [
        f"ppo_{n}_steps.zip" for n in (1024, 256, 512, 768)
    ]
    # what a kill after the 768-step checkpoint leaves: no final pair, no later checkpoint
    for name in ("model.zip", "vecnormalize.pkl"):
        (run / name).unlink()
    for name in ("ppo_1024_steps.zip", "ppo_vecnormalize_1024_steps.pkl"):
        (points / name).unlink()
    assert train.resume_point(run) == points / "ppo_768_steps.zip"
    from agents.ppo import run_files

    with pytest.raises(ValueError, match=r"no model.zip \(it stopped before it saved one\)"):
        run_files(run, best=False)  # what evaluate.py --model of it would load
    history = np.load(run / "evaluations.npz")["timesteps"].tolist()
    assert max(history) > 768  # validations of the lost part, whose best model is kept
    episodes = (run / "monitor.csv").read_text().splitlines()
    lengths = [int(line.split(",")[1]) for line in episodes[2:]]
    kept = int(np.searchsorted(np.cumsum(lengths), 768, side="right"))
    assert 0 < kept < len(lengths)
    train.main(["--resume", str(run), "--timesteps", "2048", "--no-progress"])
    err = capsys.readouterr().err
    assert f"goes on from its newest checkpoint, {points / 'ppo_768_steps.zip'} (768 steps)" in err
    assert PPO.load(run / "model.zip").num_timesteps == 2048  # 768 + 5 rollouts of 256
    after = np.load(run / "evaluations.npz")["timesteps"].tolist()
    assert after[: len(history)] == history and len(after) > len(history)
    resumed = (run / "monitor.csv").read_text().splitlines()
    assert resumed[: 2 + kept] == episodes[: 2 + kept]  # the episodes up to the checkpoint
    assert resumed[2 + kept] != episodes[2 + kept]  # then the ones trained again
    steps = sum(int(line.split(",")[1]) for line in resumed[2:])
    assert 768 <= steps <= 2048
    # a model.zip behind the newest checkpoint (a resumed session killed later) loses to it
    (points / "ppo_256_steps.zip").rename(run / "model.zip")
    newest = max(points.glob("ppo_*_steps.zip"), key=train.checkpoint_steps)
    assert train.checkpoint_steps(newest) > 256 and train.resume_point(run) == newest
    for path in [run / "model.zip", *points.glob("ppo_*_steps.zip")]:
        path.unlink()
    assert train.resume_point(run) is None
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(run)])
    assert stop.value.code == 2
    assert "it needs config.yaml, and model.zip or a checkpoint" in capsys.readouterr().err


def test_a_training_stopped_by_an_error_says_what_a_resume_goes_on_from(
    tmp_path, short_config, capsys
):
    def fail(steps: int, mean_return: float) -> bool:
        raise RuntimeError("a callback's bug")

    out = tmp_path / "run"
    argv = ["--placement", "secondary", "--out", str(out), "--config", str(short_config), *TINY]
    with pytest.raises(RuntimeError, match="a callback's bug"):  # the traceback is kept
        train.main(argv, on_evaluation=fail)  # the one validation, at 1024 steps
    newest = out / "checkpoints" / "ppo_768_steps.zip"  # 1024's comes after the validation
    assert not (out / "model.zip").exists() and newest.is_file()
    err = capsys.readouterr().err
    assert "the training stopped on an error at 1,024 steps; python train.py --resume" in err
    assert f"goes on from {newest}, once the cause is mended" in err
    train.main(["--resume", str(out), "--timesteps", "1024", "--no-progress"])
    assert (out / "model.zip").is_file()


def test_a_run_on_a_profile_named_relatively_resumes_from_another_folder(
    tmp_path, short_config, monkeypatch
):
    """config.yaml kept the profile's path as typed (``--track section.csv``), so
    ``--resume`` from another folder said the file does not exist."""
    shutil.copy(ROOT / "examples" / "fra4_synthetic_section.csv", tmp_path / "section.csv")
    monkeypatch.chdir(tmp_path)
    run = train_tiny(tmp_path / "run", short_config, "--track", "section.csv")
    kept = yaml.safe_load((run / "config.yaml").read_text())["env"]["track"]
    assert kept == str(tmp_path / "section.csv")
    monkeypatch.chdir(ROOT)
    train.main(["--resume", str(run), "--timesteps", "2048", "--no-progress"])
    assert PPOAgent.load(run, best=False).model.num_timesteps == 2048


def test_the_thread_count_is_kept_with_the_run(tmp_path, short_config, monkeypatch, capsys):
    import torch

    before = torch.get_num_threads()
    try:
        run = train_tiny(tmp_path / "run", short_config, "--threads", "1")
        assert yaml.safe_load((run / "config.yaml").read_text())["threads"] == 1
        torch.set_num_threads(2)
        train.main(["--resume", str(run), "--timesteps", "2048", "--no-progress"])
        assert torch.get_num_threads() == 1  # the run's, not the machine's
        assert yaml.safe_load((run / "config.yaml").read_text())["threads"] == 1
        assert "oversubscribed" not in capsys.readouterr().err
        monkeypatch.setattr(train, "EVERY_CORE", 1)  # a one-core machine: 2 are too many
        train.main(["--resume", str(run), "--timesteps", "3072", "--threads", "2", "--no-progress"])
        assert torch.get_num_threads() == 2
        assert "note: 2 torch threads on 1 core: oversubscribed" in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)


def test_resume_refuses_to_change_the_run(tmp_path, short_config, capsys):
    run = train_tiny(tmp_path / "run", short_config)
    config_before = (run / "config.yaml").read_text()
    for extra, named in (
        (["--placement", "both"], "--placement both (the run's: 'secondary')"),
        (["--actuator", "lag", "--seed", "0"], "--actuator lag (the run's: 'ideal')"),
        (["--seed", "1"], "--seed 1 (the run's: 0)"),
        (["--n-envs", "8"], "--n-envs 8 (the run's: 4)"),
        # its PID reference's gains
        (["--gains-dir", str(tmp_path)], f"--gains-dir {tmp_path} (the run's: not set)"),
        (["--config", str(short_config)], f"--config {short_config} (the run's hyper"),
    ):
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(run), "--timesteps", "2048", *extra])
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert f"with its own configuration, which {named}" in err
        assert "would change (start a new run for that)" in err and "--seed 0" not in err
        assert (run / "config.yaml").read_text() == config_before
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(tmp_path / "nowhere")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "not a run folder" in err and "give its run" not in err
    for inside in (run / "model.zip", next((run / "checkpoints").glob("*.zip"))):
        with pytest.raises(SystemExit) as stop:  # a file of the run: the folder is named
            train.main(["--resume", str(inside)])
        assert (
            f"not a run folder (it needs config.yaml, and model.zip or a checkpoint in "
            f"checkpoints/); give its run folder, {run}" in capsys.readouterr().err
        )
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "model.zip").write_bytes((run / "model.zip").read_bytes())
    (damaged / "config.yaml").write_text("env: [placement")
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(damaged)])
    assert stop.value.code == 2 and "config.yaml is not valid YAML" in capsys.readouterr().err
    unreadable = damaged / "config.yaml"  # another user's run, say (root reads any file)
    read_text = Path.read_text

    def denied(self, *args, **kwargs):
        if self == unreadable:
            raise PermissionError(13, "Permission denied", str(self))
        return read_text(self, *args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Path, "read_text", denied)
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(damaged)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"cannot read {unreadable}: Permission denied" in err
    edited = tmp_path / "edited"  # config.yaml edited by hand: tracebacks, before
    edited.mkdir()
    (edited / "model.zip").write_bytes((run / "model.zip").read_bytes())
    for old, new, named in (
        ("n_envs: 4", "n_envs: -1", "n_envs must be an integer >= 1, got -1"),
        ("seed: 0\n", "seed: 1.5\n", "seed must be an integer from 0 to 899,996, got 1.5"),
        ("threads: ", "threads: 0\nold_threads: ", "threads must be an integer >= 1, got 0"),
        ("timesteps: 1024", "timesteps: lots", "timesteps must be an integer >= 1, got 'lots'"),
        ("validation:", "validation: 3\nold:", "validation must be the mapping of seed"),
        ("episodes: 2", "episodes: 0", "validation episodes must be an integer from 1 to 1,000"),
        ("seed: 900000", "seed: 5", "validation seed must be an integer from 900,000 to 999,998"),
        ("seed: 900000", "seed: 999999", "validation seed must be an integer from 900,000 to"),
        ("env:\n", "env:\n  bogus_kw: 3\n", "unknown argument(s) ['bogus_kw']"),
    ):
        assert old in config_before, old
        (edited / "config.yaml").write_text(config_before.replace(old, new, 1))
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(edited), "--no-progress"])
        assert stop.value.code == 2 and f"--resume {edited}: " in (err := capsys.readouterr().err)
        assert named in err, err
    elsewhere = tmp_path / "elsewhere"  # trained on a device this machine cannot run
    elsewhere.mkdir()
    (elsewhere / "model.zip").write_bytes((run / "model.zip").read_bytes())
    (elsewhere / "config.yaml").write_text(config_before.replace("device: cpu", "device: meta"))
    with pytest.raises(SystemExit) as stop:
        train.main(["--resume", str(elsewhere), "--timesteps", "2048"])
    message = capsys.readouterr().err
    assert stop.value.code == 2 and "the run's device 'meta' cannot run here" in message
    assert "use --device cpu" in message
    here = "cuda" if torch.cuda.is_available() else "cpu"  # SB3's auto
    chosen = tmp_path / "chosen"  # a config.yaml saying auto resumes on the device auto picks
    shutil.copytree(run, chosen)
    (chosen / "config.yaml").write_text(config_before.replace("device: cpu", "device: auto"))
    train.main(["--resume", str(chosen), "--timesteps", "2048", "--no-progress"])
    assert yaml.safe_load((chosen / "config.yaml").read_text())["device"] == here
    capsys.readouterr()

    def files(folder):
        return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}

    for damaged_file, named in (  # usage errors that leave the whole run as it was
        ("model.zip", "model.zip: not a readable SB3 PPO model"),
        ("vecnormalize.pkl", "vecnormalize.pkl: not readable normalisation statistics"),
        ("vecnormalize.pkl", "vecnormalize.pkl is missing"),  # would start fresh statistics
        ("evaluations.npz", "evaluations.npz: not a readable validation history"),  # picks best
    ):
        copy = tmp_path / f"damaged-{len(list(tmp_path.glob('damaged-*')))}"
        shutil.copytree(run, copy)
        if "missing" in named:
            (copy / damaged_file).unlink()
        else:
            (copy / damaged_file).write_bytes(b"garbage")
        before = files(copy)
        with pytest.raises(SystemExit) as stop:
            train.main(["--resume", str(copy), "--timesteps", "2048", "--no-progress"])
        assert stop.value.code == 2 and named in capsys.readouterr().err
        assert files(copy) == before
    # the PID's validation figures are a cache: a damaged one is made again, the same
    cached = tmp_path / "cached"
    shutil.copytree(run, cached)
    reference = (run / "validation_reference.json").read_text()
    (cached / "validation_reference.json").write_text("{garbage")  # a traceback, before
    train.main(["--resume", str(cached), "--timesteps", "2048", "--no-progress"])
    assert (cached / "validation_reference.json").read_text() == reference
    # already at its total: nothing trained, nothing rewritten
    model_before = (run / "model.zip").read_bytes()
    assert train.main(["--resume", str(run), "--no-progress"]) == run
    assert "already at 1024 of 1024 steps: nothing to train" in capsys.readouterr().err
    assert (run / "model.zip").read_bytes() == model_before
    assert (run / "config.yaml").read_text() == config_before


def test_validation_a_w_and_the_tuned_pid_on_the_same_tracks(tmp_path, short_config, capsys):
    """The run keeps each validation episode's a_w and, as the learning curve's
    reference, the tuned PID's a_w and return on exactly the validation tracks."""
    import json

    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecMonitor
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from agents.base import make_controller, observation_for
    from agents.ppo import make_vec_env

    args = ["--out", str(tmp_path / "run"), "--config", str(short_config), *TINY]
    args[args.index("--evaluations") + 1] = "2"
    run = train.main(["--placement", "secondary", *args])
    last_line = capsys.readouterr().out.splitlines()[-1]  # what to run next, as it is
    assert last_line.endswith(f"on held-out tracks: python evaluate.py {run}")
    ev = np.load(run / "evaluations.npz")
    assert ev["weighted_rms_accel"].shape == ev["results"].shape == (2, 2)
    assert np.all((ev["weighted_rms_accel"] > 0.01) & (ev["weighted_rms_accel"] < 3.0))
    tags = set()
    for events in (run / "tb").rglob("events.out.tfevents.*"):
        tags |= set(EventAccumulator(str(events)).Reload().Tags()["scalars"])
    assert {"eval/weighted_rms_accel", "rollout/ep_weighted_rms_accel_mean"} <= tags
    # the PID through an env built and seeded as EvalCallback's
    config = yaml.safe_load((run / "config.yaml").read_text())
    val = config["validation"]
    kw = {**config["env"], "observation": observation_for("pid")}
    pid = make_controller("pid", gym.make("QuarterBogie-v0", **kw))
    venv = VecMonitor(
        make_vec_env(kw, val["episodes"], val["seed"]), info_keywords=(train.COMFORT_KEY,)
    )
    venv.seed(val["seed"])
    a_w = []

    def keep(locals_, globals_):
        if locals_["done"]:
            a_w.append(locals_["info"][train.COMFORT_KEY])

    returns, _ = evaluate_policy(
        pid, venv, n_eval_episodes=val["episodes"], return_episode_rewards=True, callback=keep
    )
    reference = json.loads((run / "validation_reference.json").read_text())["pid"]
    assert reference["return"] == pytest.approx(np.mean(returns), rel=1e-6)
    assert reference["weighted_rms_accel"] == pytest.approx(np.mean(a_w), rel=1e-9)
    line = train.validation_summary(run)  # what train.py prints at the end
    last, pid_a_w = ev["weighted_rms_accel"][-1].mean(), reference["weighted_rms_accel"]
    assert f"validation tracks: a_w {last:.4f}" in line and f"{pid_a_w:.4f} (the best" in line
    # the run trains on mixed tracks, the shipped PID was tuned on random ones: said
    tuned_on = "random tracks, fra4 at 30 m/s, in 10-s episodes"  # the run's are 1 s
    assert f"the PID tuned on other tracks ({tuned_on}) {pid_a_w:.4f}" in line
    best = PPOAgent.load(run).model.num_timesteps  # the best model is the one named
    row = ev["timesteps"].tolist().index(best)
    assert f"{ev['weighted_rms_accel'][row].mean():.4f} for the best model ({best:,} steps" in line
    change = 100 * (ev["weighted_rms_accel"][row].mean() / pid_a_w - 1)  # a tiny run: above
    side = "above" if change > 0 else "below"
    assert f"(the best {abs(change):.1f} % {side} it)" in line
    # kept with the PID's gains: figures of other gains (re-tuned since) are run again
    assert reference["gains"] == json.loads(json.dumps(pid.gains_dict()))
    path = run / "validation_reference.json"
    stale = json.loads(path.read_text())
    stale["pid"].update(weighted_rms_accel=9.0, gains={"secondary": {"kp": 1.0}})
    path.write_text(json.dumps(stale))
    again = train.validation_reference(config, run)["pid"]
    assert again["weighted_rms_accel"] == pytest.approx(np.mean(a_w), rel=1e-9)
    assert json.loads(path.read_text())["pid"] == again == reference


@pytest.mark.parametrize(
    ("stop", "started_ignoring_sigint"),
    [(signal.SIGINT, False), (signal.SIGINT, True), (signal.SIGTERM, False)],
)
def test_interrupt_leaves_a_loadable_model(tmp_path, short_config, stop, started_ignoring_sigint):
    """Ctrl-C saves and exits 130, also when the process started with SIGINT ignored
    (Python then installs no KeyboardInterrupt handler of its own). A SIGTERM (kill,
    timeout, a batch scheduler) saves too and exits 143; it ended the process at once,
    before, losing the training since the last checkpoint."""
    out = tmp_path / "run"

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    proc = subprocess.Popen(
        [
            sys.executable,
            "-X",
            "faulthandler",  # a hang below dumps every thread's stack on SIGABRT
            "train.py",
            "--placement",
            "secondary",
            "--out",
            str(out),
            "--config",
            str(short_config),
            "--timesteps",
            "10000000",
            "--n-envs",
            "4",
            "--no-progress",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=ignore_sigint if started_ignoring_sigint else None,
    )
    deadline = time.time() + 120
    while not (out / "checkpoints").exists() or not (out / "tb").exists():
        assert time.time() < deadline and proc.poll() is None, (
            proc.stderr.read() if proc.poll() else ""
        )
        time.sleep(0.5)
    time.sleep(3.0)  # let it learn a little
    proc.send_signal(stop)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate()
        pytest.fail(
            f"train.py did not stop within 120 s of {stop.name}; its stacks:\n{err[-6000:]}"
        )
    assert proc.returncode == 128 + stop, err
    assert "Resume with:" in err and "--resume" in err
    assert ("interrupted by SIGTERM at" in err) == (stop == signal.SIGTERM)
    agent = PPOAgent.load(out, best=False)
    assert agent.model.num_timesteps > 0
    assert (out / "vecnormalize.pkl").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


def validation_return(agent, config):
    """Mean return of ``agent`` on the run's validation tracks, as EvalCallback seeds them."""
    from agents.rollout import run_episodes

    val = config["validation"]
    seeds = [val["seed"] + i for i in range(val["episodes"])]
    return run_episodes(agent, config["env"], seeds).returns.mean()


def test_every_saved_model_comes_with_the_statistics_it_was_validated_with(tmp_path, short_config):
    """The best model and each checkpoint, loaded from the run, score on the validation
    tracks what EvalCallback recorded for them when they were saved (its float32 sums:
    2e-6). Seed 5 is a run whose best evaluation is its first, so the final statistics
    have moved on: with them the best model scores otherwise, by 1e-3."""
    args = ["--seed", "5", "--timesteps", "1280", "--evaluations", "5"]  # 5 evaluations,
    run = train_tiny(tmp_path / "run", short_config, *args)  # and 5 checkpoints beside them
    config = yaml.safe_load((run / "config.yaml").read_text())
    ev = np.load(run / "evaluations.npz")
    recorded = dict(zip(ev["timesteps"].tolist(), ev["results"].mean(axis=1), strict=True))
    best = int(ev["timesteps"][np.argmax(ev["results"].mean(axis=1))])
    assert best < ev["timesteps"][-1]  # the case this test is about
    agent = PPOAgent.load(run)
    assert agent.model.num_timesteps == best
    assert agent.files == (run / "best_model.zip", run / "best_vecnormalize.pkl")
    assert validation_return(agent, config) == pytest.approx(recorded[best], rel=2e-6)
    checkpoints = sorted(
        (run / "checkpoints").glob("ppo_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])
    )
    assert len(checkpoints) == len(recorded)
    for path in checkpoints:
        checkpoint = PPOAgent.load(path)
        steps = checkpoint.model.num_timesteps
        assert validation_return(checkpoint, config) == pytest.approx(recorded[steps], rel=2e-6)
    final = PPOAgent.load(run, best=False)
    agent.mean, agent.var = final.mean, final.var  # the pairing this replaced
    assert abs(validation_return(agent, config) / recorded[best] - 1) > 1e-4

    # A run from before best_vecnormalize.pkl was kept: the final model, with a warning...
    (run / "best_vecnormalize.pkl").unlink()
    with pytest.warns(UserWarning, match="without its normalisation statistics.*final model"):
        assert PPOAgent.load(run).model.num_timesteps == ev["timesteps"][-1]
    with pytest.raises(ValueError, match="load the run's model.zip instead"):
        PPOAgent.load(run / "best_model.zip")
    # ...unless no training step followed the best model's save: then they are its own.
    (run / "best_model.zip").write_bytes(checkpoints[-1].read_bytes())  # the last, 1280 steps
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        legacy = PPOAgent.load(run)
    assert legacy.model.num_timesteps == 1280
    np.testing.assert_array_equal(legacy.mean, final.mean)


def test_evaluations_are_written_only_atomically(tmp_path, short_config, monkeypatch):
    """evaluations.npz is never written in place (SB3's EvalCallback log_path would)."""
    writes = []
    savez = np.savez
    monkeypatch.setattr(
        np, "savez", lambda file, *a, **k: writes.append(file) or savez(file, *a, **k)
    )
    run = train_tiny(tmp_path / "run", short_config, "--evaluations", "2", "--timesteps", "512")
    assert len(writes) == 2 and not any(isinstance(f, (str, Path)) for f in writes)
    assert np.load(run / "evaluations.npz")["results"].shape == (2, 2)


def test_a_ctrl_c_while_saving_leaves_the_model_and_its_statistics_together(
    tmp_path, ctrl_c_raises
):
    """A Ctrl-C in the middle of a save is held off until both files are in place."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.ppo import save_model_and_stats

    class Interrupted:
        def save(self, path):
            Path(path).write_text("model")
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C between writing and renaming

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("QuarterBogie-v0")]))
    with pytest.raises(KeyboardInterrupt):
        save_model_and_stats(Interrupted(), venv, tmp_path / "best_model.zip")
    assert (tmp_path / "best_model.zip").read_text() == "model"
    assert VecNormalize.load(str(tmp_path / "best_vecnormalize.pkl"), venv.venv).obs_rms.count
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best_model.zip", "best_vecnormalize.pkl"]


def test_mismatched_env_is_refused(tmp_path, short_config):
    run = train_tiny(tmp_path / "run", short_config)
    with pytest.raises(ValueError, match="trained for placement='secondary'.*'both'"):
        PPOAgent.load(run, env=gym.make("QuarterBogie-v0", placement="both"))
    with pytest.raises(ValueError, match="trained for actuator='ideal'.*'lag'"):
        PPOAgent.load(run, env=gym.make("QuarterBogie-v0", actuator="lag"))
    with pytest.raises(ValueError, match="trained for observation='sensors'.*'full'"):
        PPOAgent.load(run, env=gym.make("QuarterBogie-v0", observation="full"))
    with pytest.raises(ValueError, match="trained for dt=0.01, the env has dt=0.02"):
        PPOAgent.load(run, env=gym.make("QuarterBogie-v0", dt=0.02))
    agent = PPOAgent.load(run)  # run_episodes asks the policy before it drives the env
    with pytest.raises(ValueError, match="trained for placement='secondary'.*'primary'"):
        run_episodes(agent, {"placement": "primary"}, [0])
    with pytest.raises(ValueError, match="does not exist"):
        PPOAgent.load(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="no config.yaml"):
        PPOAgent.load(tmp_path)


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_cli_help_and_bad_arguments(capsys):
    bad = run_cli("--placement", "roof")  # a real process: a usage message, no traceback
    assert bad.returncode == 2 and "invalid choice: 'roof'" in bad.stderr
    assert "usage:" in bad.stderr and "Traceback" not in bad.stderr
    run_here = functools.partial(call_main, capsys, train.main)
    help_text = run_here("--help")
    assert help_text.returncode == 0
    for flag in (
        "--placement",
        "--actuator",
        "--track",
        "--observation",
        "--timesteps",
        "--n-envs",
        "--seed",
        "--out",
        "--config",
        "--resume",
        "--device",
    ):
        assert flag in help_text.stdout
    missing = run_here()
    assert missing.returncode == 2 and "--placement is required" in missing.stderr
    bad_track = run_here("--placement", "secondary", "--track", "cobbles")
    assert bad_track.returncode == 2 and "unknown track 'cobbles'" in bad_track.stderr
    assert "Traceback" not in bad_track.stderr
    no_threads = run_here("--placement", "secondary", "--threads", "0")
    assert no_threads.returncode == 2 and "--threads must be >= 1, got 0" in no_threads.stderr
    many = run_here("--placement", "secondary", "--eval-episodes", "5000")
    assert many.returncode == 2 and "--eval-episodes must be at most 1000" in many.stderr
    huge = run_here("--placement", "secondary", "--n-envs", "100000")  # a 100 M-step rollout
    assert huge.returncode == 2 and "102,400,000 steps, more than the" in huge.stderr
    no_gains = run_here("--placement", "secondary", "--gains-dir", "no/such/dir")
    assert no_gains.returncode == 2 and "--gains-dir no/such/dir is not a folder" in no_gains.stderr


def test_an_out_that_is_a_file_is_a_usage_error_and_the_file_is_kept(tmp_path, capsys):
    out = tmp_path / "notes.txt"
    out.write_text("mine")
    res = call_main(capsys, train.main, "--placement", "secondary", "--out", str(out))
    assert res.returncode == 2 and "is a file, not a folder" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and out.read_text() == "mine"
    inside = out / "run"  # a traceback from mkdir, before
    res = call_main(capsys, train.main, "--placement", "secondary", "--out", str(inside))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"--out {inside}: cannot make a folder there (Not a directory)" in res.stderr


def test_cli_bad_profile_and_device_leave_no_run_folder(tmp_path, capsys):
    run_here = functools.partial(call_main, capsys, train.main)
    malformed = tmp_path / "section.csv"
    malformed.write_text("distance,level\n0,0\n1,abc\n")
    out = tmp_path / "run"
    for args, message in (
        (["--track", str(malformed)], "section.csv:3: expected numbers"),
        (["--device", "gpu"], "unknown --device 'gpu'"),
        # SB3 would train on the CPU instead, silently, with config.yaml saying meta/cuda
        (["--device", "meta"], "--device 'meta' cannot run here"),
        *([] if torch.cuda.is_available() else [(["--device", "cuda"], "cannot run here")]),
    ):
        res = run_here("--placement", "secondary", "--out", str(out), *args)
        assert res.returncode == 2 and message in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and not out.exists()
    # SB3's auto: CUDA where torch has it, else the CPU; config.yaml names the one chosen
    assert train.check_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert train.check_device("cpu") == "cpu"


def test_a_config_env_that_contradicts_the_command_line_is_refused(tmp_path, capsys):
    """The file's sections are picked by --placement and --actuator, so its env may not
    set them otherwise (it was silently overridden)."""
    run_here = functools.partial(call_main, capsys, train.main)
    out = tmp_path / "run"
    config = tmp_path / "env.yml"
    for env, message in (
        ("{placement: roof}", "its env sets placement='roof', but the case is placement"),
        ("{actuator: lag}", "its env sets actuator='lag', but the case is actuator 'ideal'"),
    ):
        config.write_text(f"secondary: {{env: {env}}}\n")
        res = run_here("--placement", "secondary", "--out", str(out), "--config", str(config))
        assert res.returncode == 2 and message in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and not out.exists()
    config.write_text("secondary: {env: {placement: secondary, actuator: ideal}}\n")
    args = train.parse_args(["--placement", "secondary", "--config", str(config)])
    assert train.resolve(args, "train.py")["env"]["placement"] == "secondary"  # the same: fine
    # An env argument of the file the env refuses: the file is named (the env's words
    # alone, before, as if the command line had given it)
    config.write_text("secondary: {env: {speed: -3}}\n")
    res = run_here("--placement", "secondary", "--out", str(out), "--config", str(config))
    assert res.returncode == 2 and not out.exists()
    assert f"train.py: error: hyperparameter file {config}: its env: speed must be > 0 m/s" in (
        res.stderr
    )
    res = run_here("--placement", "secondary", "--out", str(out), "--speed", "-3")
    assert "train.py: error: speed must be > 0 m/s, got -3.0" in res.stderr  # the flag's own
    config.write_text("secondary: {env: {speed: 30}}\n")  # the flag's fault, not the file's
    argv = ["--placement", "secondary", "--out", str(out), "--config", str(config)]
    res = run_here(*argv, "--preview", "100")
    assert res.returncode == 2 and "preview_seconds must be at most 10 s" in res.stderr
    assert "hyperparameter file" not in res.stderr


def test_a_key_given_twice_in_a_hyperparameter_file_is_refused(tmp_path, capsys):
    """PyYAML keeps the later of two equal keys unsaid: n_steps 512 then 256 trained
    with 256, and a section written twice lost its first half."""
    out = tmp_path / "run"
    config = tmp_path / "ppo.yml"
    for text, key, first, line in (
        ("secondary:\n  n_steps: 512\n  n_steps: 256\n", "n_steps", 2, 3),
        ("secondary:\n  n_steps: 512\nsecondary:\n  n_epochs: 2\n", "secondary", 1, 3),
        ("default:\n  env: {speed: 20, speed: 30}\n", "speed", 2, 2),
    ):
        config.write_text(text)
        argv = ["--placement", "secondary", "--out", str(out), "--config", str(config)]
        res = call_main(capsys, train.main, *argv)
        assert res.returncode == 2 and not out.exists()
        assert f"hyperparameter file {config} is not valid YAML" in res.stderr
        assert f"found the key {key!r} a second time (the first is on line {first})" in (res.stderr)
        assert f"line {line}, column" in res.stderr


def test_a_hyperparameter_ppo_refuses_is_a_usage_error_and_leaves_no_run_folder(tmp_path, capsys):
    run_here = functools.partial(call_main, capsys, train.main)
    out = tmp_path / "run"
    for setting, message in (  # what only torch checks, named with the error it gave
        ("policy_kwargs: {optimizer_kwargs: {bogus: 1}}", "unexpected keyword argument 'bogus'"),
        (  # SB3's assert: a traceback, before
            "policy_kwargs: {squash_output: true}",
            "AssertionError: squash_output=True is only available when using gSDE (use_sde=True)",
        ),
    ):
        config = tmp_path / "bad.yml"
        config.write_text(f"default: {{{setting}}}\n")
        res = run_here("--placement", "secondary", "--out", str(out), "--config", str(config))
        assert res.returncode == 2, res.stderr
        assert "PPO could not be built from the hyperparameters" in res.stderr
        assert message in res.stderr and "Traceback" not in res.stderr
        assert not out.exists()
    # A folder the user made is kept, with what it held.
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    res = run_here("--placement", "secondary", "--out", str(out), "--config", str(config))
    assert res.returncode == 2 and sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_hyperparameter_file_setting_nothing_for_the_case_is_warned_of(tmp_path):
    """A --config of only a `primary:` section, or an empty one, trained a secondary
    run on the shipped settings without a word; a file that sets anything for the case
    is not warned of."""
    import warnings

    from rail_env.user_warnings import RailEnvWarning

    mine = tmp_path / "mine.yml"
    shipped = load_hyperparams("secondary", "ideal")
    for text, said in (
        ("primary: {n_steps: 512}\nboth-lag: {}\n", r"its sections \['primary'\] are for other"),
        ("", "it holds no settings"),
        ("secondary-lag: {n_steps: 512}\n", r"those that apply: \['default', 'secondary', 'se"),
    ):
        mine.write_text(text)
        with pytest.warns(
            RailEnvWarning, match=f"mine.yml sets nothing for secondary-ideal .*{said}"
        ):
            assert load_hyperparams("secondary", "ideal", mine) == shipped
    for text in ("default: {n_steps: 512}\n", "secondary-ideal: {gamma: 0.98}\n"):
        mine.write_text(text)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert load_hyperparams("secondary", "ideal", mine) != shipped


def test_hyperparams_resolve_per_case(tmp_path):
    hp = load_hyperparams("both", "hydraulic")
    assert hp["n_envs"] == 8 and hp["n_timesteps"] == 2000000
    assert hp["env"]["track"] == "random"
    # A file's policy_kwargs and normalize add to the shipped ones key by key, as env does:
    # changing log_std_init keeps the case's net_arch.
    shipped = yaml.safe_load((ROOT / "agents" / "hyperparams" / "ppo.yml").read_text())
    mine = tmp_path / "mine.yml"
    mine.write_text("default: {policy_kwargs: {log_std_init: -2.0}, normalize: {gamma: 0.9}}\n")
    hp = load_hyperparams("both", "hydraulic", mine)
    case = shipped["both-hydraulic"]
    assert hp["policy_kwargs"] == {**case["policy_kwargs"], "log_std_init": -2.0}
    assert hp["normalize"] == {**case["normalize"], "gamma": 0.9}
    bad = tmp_path / "bad.yml"
    bad.write_text("default: {learning_rat: 0.1}\n")
    with pytest.raises(ValueError, match=r"unknown hyperparameter\(s\) \['learning_rat'\]"):
        load_hyperparams("secondary", "ideal", bad)


@pytest.mark.parametrize(
    ("setting", "message"),
    [  # each one SB3 took with a traceback, or trained on nonsense with, before
        ("n_epochs: 0", "n_epochs must be an integer >= 1, got 0"),  # UnboundLocalError
        ("batch_size: 1", "batch_size must be an integer >= 2"),  # AssertionError
        ("n_steps: 2.5", "n_steps must be an integer >= 1, got 2.5"),
        ("gamma: 1.5", "gamma must be a number in (0, 1], got 1.5"),  # NaN losses
        ("gae_lambda: -0.1", "gae_lambda must be a number in [0, 1]"),
        ("learning_rate: -1.0", "learning_rate must be a number > 0, got -1.0"),
        ("learning_rate: lin_-1", "learning_rate must be a number > 0 or 'lin_<start>'"),
        ("clip_range: 0", "clip_range must be a number > 0, got 0"),
        ("ent_coef: .nan", "ent_coef must be a finite number >= 0, got nan"),
        ("max_grad_norm: 0", "max_grad_norm must be a finite number > 0"),
        ("target_kl: -1", "target_kl must be null or a number > 0"),  # silently never stops
        ("use_sde: yes please", "use_sde must be true or false"),
        ("policy: CnnPolicy", "policy must be 'MlpPolicy'"),
        ("policy_kwargs: {net_arch: [64, x]}", "policy_kwargs.net_arch must be a list of layer"),
        ("policy_kwargs: {net_arch: [0]}", "policy_kwargs.net_arch must be a list of layer"),
        ("policy_kwargs: {net_arch: {pi: [8]}}", "policy_kwargs.net_arch must be a list of layer"),
        ("policy_kwargs: {ortho_init: 1}", "policy_kwargs.ortho_init must be true or false"),
        (
            "policy_kwargs: {activation_fn: nn.ReLU}",  # a name (ReLU): a file holds no class
            "policy_kwargs.activation_fn must be the name of one of torch.nn's activations",
        ),
        ("policy_kwargs: {optimizer_class: Adam}", "unknown policy_kwargs option(s)"),
        ("normalize: {foo: 1}", "unknown normalize option(s) ['foo']"),  # TypeError
        ("normalize: {gamma: 2}", "normalize.gamma must be a number in (0, 1], got 2"),
        ("normalize: {clip_obs: -1}", "normalize.clip_obs must be a finite number > 0"),
    ],
)
def test_hyperparameters_out_of_range_are_refused_naming_the_file(tmp_path, setting, message):
    bad = tmp_path / "bad.yml"
    bad.write_text(f"default:\n  {setting}\n")
    with pytest.raises(ValueError) as error:
        load_hyperparams("secondary", "ideal", bad)
    assert str(error.value).startswith(f"hyperparameter file {bad}: ") or "lin_" in setting
    assert message in str(error.value)


def test_a_rollout_of_one_step_is_a_usage_error(tmp_path, capsys):
    config = tmp_path / "one.yml"
    config.write_text("default: {n_steps: 1, batch_size: 2}\n")
    out = tmp_path / "run"
    argv = ["--placement", "secondary", "--config", str(config), "--n-envs", "1", "--out", str(out)]
    res = call_main(capsys, train.main, *argv)
    assert res.returncode == 2 and "n_envs x n_steps must be at least 2" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()


def test_timesteps_may_be_written_2e6(capsys):
    for text, steps in (("2e6", 2_000_000), ("2_000_000", 2_000_000), ("512", 512)):
        assert (
            train.parse_args(["--placement", "secondary", "--timesteps", text]).timesteps == steps
        )
    res = call_main(capsys, train.main, "--placement", "secondary", "--timesteps", "1.5")
    assert res.returncode == 2 and "not a whole number of steps: '1.5'" in res.stderr


def test_hyperparameters_in_exponent_notation_are_numbers(tmp_path):
    """PyYAML reads 3e-4 as text (YAML 1.1 wants 3.0e-4); the files are read as YAML 1.2."""
    path = tmp_path / "hp.yml"
    path.write_text("default:\n  learning_rate: 3e-4\n  n_timesteps: 2e6\n  env: {speed: 2.5e1}\n")
    hp = load_hyperparams("secondary", "ideal", path)
    assert hp["learning_rate"] == 3e-4 and hp["n_timesteps"] == 2_000_000
    assert isinstance(hp["n_timesteps"], int) and hp["env"]["speed"] == 25.0
    path.write_text("default: {n_timesteps: 2.5e0}\n")
    with pytest.raises(ValueError, match="n_timesteps must be an integer >= 1, got 2.5"):
        load_hyperparams("secondary", "ideal", path)


def test_a_hyperparameter_file_saved_as_utf_16_or_with_a_mark_reads_as_utf_8(tmp_path):
    """Windows editors save "Unicode" as UTF-16 with its byte-order mark, and PowerShell 5's
    ``>`` writes it too; Notepad's "UTF-8 with BOM" marks UTF-8: each reads as the plain
    file (the first was refused as not UTF-8)."""
    text = "# Drehgestell für 12 t\ndefault:\n  n_epochs: 5\n  env: {params: {coach_mass: 12000}}\n"
    plain = tmp_path / "plain.yml"
    plain.write_text(text, encoding="utf-8")
    expected = load_hyperparams("secondary", "ideal", plain)
    assert expected["n_epochs"] == 5 and expected["env"]["params"]["coach_mass"] == 12000
    for encoding in ("utf-16", "utf-16-be", "utf-8-sig"):
        path = tmp_path / f"{encoding}.yml"
        mark = "\ufeff" if encoding == "utf-16-be" else ""  # -be writes no mark of itself
        path.write_text(mark + text, encoding=encoding)
        assert load_hyperparams("secondary", "ideal", path) == expected, encoding


def test_linear_schedule_decays_the_learning_rate(tmp_path, short_config):
    config = yaml.safe_load(short_config.read_text())
    config["default"]["learning_rate"] = "lin_1e-3"
    path = tmp_path / "lin.yml"
    path.write_text(yaml.safe_dump(config))
    run = train_tiny(tmp_path / "run", path)
    from stable_baselines3 import PPO

    model = PPO.load(run / "model.zip")
    assert model.lr_schedule(1.0) == pytest.approx(1e-3)
    assert model.lr_schedule(0.25) == pytest.approx(2.5e-4)
    # SB3 sets the rate after each rollout: the last update ran at the schedule's end
    assert model.policy.optimizer.param_groups[0]["lr"] == 0.0
    config["default"]["learning_rate"] = "fast"
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match=r"learning_rate must be a number > 0 or 'lin_<start>'"):
        load_hyperparams("secondary", "ideal", path)


def test_a_trained_run_is_never_overwritten(tmp_path, short_config, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["--placement", "secondary", "--config", str(short_config), *TINY]
    first = train.main(args)
    second = train.main(args)
    assert first == Path("runs/ppo-secondary-ideal-s0")
    assert second == Path("runs/ppo-secondary-ideal-s0-2")
    with pytest.raises(SystemExit) as exc:
        train.main([*args, "--out", str(first)])
    assert exc.value.code == 2


def test_a_run_folder_in_use_is_left_to_its_train_py(tmp_path, short_config, monkeypatch, capsys):
    """A run writes model.zip only at its end: a second train.py started meanwhile took
    the same default folder, and the two wrote into each other's files."""
    import contextlib

    monkeypatch.chdir(tmp_path)
    args = ["--placement", "secondary", "--config", str(short_config), *TINY]
    busy = Path("runs/ppo-secondary-ideal-s0")
    busy.mkdir(parents=True)
    with contextlib.ExitStack() as other:  # another train.py, still training there
        assert train.claim(busy, other)
        done = train.main(args)
        assert done == Path("runs/ppo-secondary-ideal-s0-2")
        assert train.claim(done, other)  # and another resuming that one
        for argv in ([*args, "--out", str(busy)], ["--resume", str(done), "--timesteps", "2048"]):
            with pytest.raises(SystemExit) as stop:
                train.main(argv)
            assert stop.value.code == 2 and "is in use: another train.py" in capsys.readouterr().err
        assert sorted(p.name for p in busy.iterdir()) == [train.LOCK_NAME]  # nothing written
    assert train.main(args) == busy  # free again: the other's end released it
    crashed = Path("runs/ppo-secondary-ideal-s0-3")  # started, killed before its model.zip
    (busy / "model.zip").rename(crashed.with_name("elsewhere.zip"))
    shutil.copytree(busy, crashed)
    assert train.main(args) == Path("runs/ppo-secondary-ideal-s0-4")  # left as it was


def test_an_out_holding_an_earlier_run_s_files_is_refused_and_left_as_it_was(
    tmp_path, short_config, capsys
):
    """--out on a run that crashed before its model.zip (its config and checkpoints kept):
    a usage error naming the files, nothing touched. Before, the new run overwrote its
    config.yaml and put its checkpoints beside the old ones. A folder of other files
    takes a run."""
    run = train_tiny(tmp_path / "run", short_config)
    crashed = tmp_path / "crashed"
    shutil.copytree(run, crashed)
    (crashed / "model.zip").unlink()
    (crashed / "vecnormalize.pkl").unlink()
    before = {p: p.read_bytes() for p in crashed.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit) as stop:
        train_tiny(crashed, short_config)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"{crashed} holds an earlier run's files (config.yaml" in err
    assert "checkpoints" in err and "choose another --out" in err
    assert {p: p.read_bytes() for p in crashed.rglob("*") if p.is_file()} == before
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "README.txt").write_text("my notes")
    assert train_tiny(notes, short_config) == notes
    assert (notes / "model.zip").is_file() and (notes / "README.txt").read_text() == "my notes"


def test_a_budget_below_one_rollout_evaluates_and_checkpoints_once(tmp_path, short_config, capsys):
    # 8 steps with 4 envs x 64 steps a rollout: PPO runs the whole rollout (256 steps).
    # The policy is the same all through it, so one evaluation and one checkpoint.
    args = ["--placement", "secondary", "--out", str(tmp_path / "run"), "--config"]
    tiny = [*TINY[2:6], "--evaluations", "10", "--no-progress"]  # --n-envs 4, 2 episodes
    run = train.main([*args, str(short_config), "--timesteps", "8", *tiny])
    err = capsys.readouterr().err
    assert "whole rollouts (4 envs x 64 steps): 256 steps for the 8 asked (less than" in err
    assert (
        "train.py: note: 10 evaluations asked, but the run has 1 rollout and validates once "
        "a rollout at most"
    ) in err
    ev = np.load(run / "evaluations.npz")
    assert ev["timesteps"].tolist() == [256]
    assert len(list((run / "checkpoints").glob("ppo_*_steps.zip"))) == 1


def test_a_budget_between_rollouts_says_what_ppo_will_run(tmp_path, short_config, capsys):
    # 300 steps with 4 envs x 64 steps a rollout: two whole rollouts, 512 steps.
    args = ["--placement", "secondary", "--out", str(tmp_path / "run"), "--config"]
    tiny = [*TINY[2:6], "--evaluations", "1", "--no-progress"]
    run = train.main([*args, str(short_config), "--timesteps", "300", *tiny])
    err = capsys.readouterr().err
    assert "PPO trains in whole rollouts (4 envs x 64 steps): 512 steps for the 300 asked\n" in err
    assert "evaluations asked" not in err  # 1 of 2 rollouts: no note
    assert yaml.safe_load((run / "timing.yaml").read_text())["steps"] == 512


def test_a_linear_schedule_spans_the_steps_ppo_runs(tmp_path, short_config):
    # lin_1e-3 over 300 steps asked, 512 run (two rollouts of 4 envs x 64 steps). SB3 sets
    # the rate before each update from the steps done over the total; the first update
    # comes after 256 steps: 1e-3 x (1 - 256/512) = 5e-4, not 1e-3 x (1 - 256/300).
    # (TensorBoard gets it at the validation, at 300 steps; the last update's is not
    # written: SB3 writes its logs before an update.)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = yaml.safe_load(short_config.read_text())
    config["default"]["learning_rate"] = "lin_1e-3"
    path = tmp_path / "lin.yml"
    path.write_text(yaml.safe_dump(config))
    args = ["--placement", "secondary", "--out", str(tmp_path / "run"), "--config", str(path)]
    tiny = [*TINY[2:6], "--evaluations", "1", "--no-progress"]
    run = train.main([*args, "--timesteps", "300", *tiny])
    (events,) = (run / "tb").rglob("events.out.tfevents.*")
    rates = EventAccumulator(str(events.parent)).Reload().Scalars("train/learning_rate")
    assert [r.value for r in rates] == pytest.approx([5e-4])


def test_a_config_file_overrides_the_shipped_one_key_by_key(tmp_path):
    shipped = load_hyperparams("secondary", "hydraulic")
    path = tmp_path / "mine.yml"
    path.write_text("default:\n  learning_rate: 3.0e-4\n  env: {speed: 20.0}\n")
    mine = load_hyperparams("secondary", "hydraulic", path)
    assert mine["learning_rate"] == 3.0e-4 and shipped["learning_rate"] == 1.0e-4
    assert mine["env"] == {**shipped["env"], "speed": 20.0}
    # what the file leaves out stays as shipped: ppo.yml's 32 envs for the servo, not 16
    assert {k: v for k, v in mine.items() if k not in ("learning_rate", "env")} == {
        k: v for k, v in shipped.items() if k not in ("learning_rate", "env")
    }
    assert mine["n_envs"] == 32 and mine["n_steps"] == 1024
    # the file's keys win over the shipped ones, whatever the section
    path.write_text("default: {n_envs: 8}\n")
    assert load_hyperparams("secondary", "hydraulic", path)["n_envs"] == 8
    path.write_text("env_kwargs: {speed: -3}\n")  # not a section: it would be ignored
    with pytest.raises(ValueError, match=r"unknown section\(s\) \['env_kwargs'\]; valid sect"):
        load_hyperparams("secondary", "ideal", path)
    path.write_text("defualt: {n_envs: 8}\n")  # misspelt: the nearest section is named
    with pytest.raises(ValueError, match=r"\['defualt'\] \('defualt': did you mean 'default'"):
        load_hyperparams("secondary", "ideal", path)
    path.write_text("secondary: 3\n")
    with pytest.raises(ValueError, match=r"section 'secondary' must be a mapping, got 3"):
        load_hyperparams("secondary", "ideal", path)
    bad = subprocess.run(
        [sys.executable, "train.py", "--placement", "primary", "--config", str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "must be a mapping" in bad.stderr


@pytest.mark.parametrize("seed", ["899990", "-1", "1000000"])
def test_training_seeds_stay_off_the_validation_and_evaluation_tracks(seed, capsys):
    with pytest.raises(SystemExit) as stop:
        train.main(["--placement", "secondary", "--seed", seed, "--n-envs", "16"])
    assert stop.value.code == 2
    assert "they must lie in [0, 900000)" in capsys.readouterr().err


def test_usage_errors_come_before_torch_is_imported():
    # torch and python-control take 2-2.5 s each to import: --help and a bad argument
    # answer without them.
    code = (
        "import sys, train\n"
        "for argv in (['--help'], ['--placement', 'roof']):\n"
        "    try:\n"
        "        train.parse_args(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3', 'control') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.splitlines()[-1] == "[]", out.stderr


@pytest.mark.parametrize(
    ("command", "absent"),
    [
        (["train.py"], ("torch", "stable_baselines3", "scipy.stats", "matplotlib", "optuna")),
        (["evaluate.py"], ("torch", "stable_baselines3", "matplotlib", "optuna")),
        (
            ["-m", "agents.tune"],
            ("torch", "stable_baselines3", "scipy.stats", "scipy.optimize", "matplotlib"),
        ),
    ],
)
def test_help_loads_no_heavy_library(command, absent):
    """`--help` answers in a fraction of a second: each of these costs 0.5-2.5 s to
    import (a limit's import from agents.evaluation once pulled scipy.stats into
    train.py and agents.tune, 0.6 -> 1.4 s)."""
    root = Path(__file__).resolve().parent.parent
    code = (
        "import contextlib, io, runpy, sys\n"
        f"command = {command!r}\n"
        "sys.argv = [command[-1], '--help']\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    if command[0] == '-m':\n"
        "        runpy.run_module(command[1], run_name='__main__')\n"
        "    else:\n"
        "        runpy.run_path(command[0], run_name='__main__')\n"
        f"print([m for m in {absent!r} if m in sys.modules])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]", (out.stdout, out.stderr)


def test_a_pid_that_cannot_be_built_leaves_a_note_not_a_reference(tmp_path, monkeypatch, capsys):
    """Damaged tuned gains: the run trains on without the PID's reference line, and says
    why (before, silently)."""
    import agents.base

    (tmp_path / "gains").mkdir()
    (tmp_path / "gains" / "pid-secondary-ideal.json").write_text("{")
    monkeypatch.setattr(agents.base.resources, "files", lambda _: tmp_path)
    config = {
        "env": {"placement": "secondary", "actuator": "ideal"},
        "validation": {"seed": 900000, "episodes": 1, "evaluations": 1},
    }
    assert train.validation_reference(config, tmp_path) is None
    err = capsys.readouterr().err
    assert "note: no PID reference on the validation tracks" in err
    assert "not readable tuned gains" in err


def test_a_stop_lost_in_a_c_callback_still_stops_the_training_without_a_message(capsys):
    """A KeyboardInterrupt raised inside a C callback is swallowed (Python prints
    "Exception ignored ..." with a traceback): the request is kept, PPO's loop stops at
    its next step, and that message is not printed."""
    import threading
    from types import SimpleNamespace

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")
    interrupt = train._Interrupt()
    with interrupt.installed():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs, and raises, in here
        except KeyboardInterrupt as lost:  # swallowed, as a C callback does, and said so
            info = {"exc_type": type(lost), "exc_value": lost, "exc_traceback": None}
            sys.unraisablehook(SimpleNamespace(**info, err_msg=None, object=None))
    assert interrupt.requested and interrupt.signum == signal.SIGTERM
    assert interrupt.callback()._on_step() is False  # learn() stops, then the run is saved
    assert "Exception ignored" not in capsys.readouterr().err


def test_a_full_disk_stops_training_with_one_line_and_a_resume_goes_on(
    tmp_path, short_config, capsys
):
    """ENOSPC as torch's zip writer gives it (a RuntimeError raised while handling the
    OSError), here at the validation: before, a traceback of three exceptions and no
    word of what is kept. Once there is room, --resume goes on from the checkpoint."""
    import errno
    import os

    def disk_full(steps: int, mean_return: float) -> bool:
        try:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] unexpected pos")  # noqa: B904 (as torch: raised while handling)

    out = tmp_path / "run"
    argv = ["--placement", "secondary", "--out", str(out), "--config", str(short_config), *TINY]
    with pytest.raises(SystemExit) as stop:
        train.main(argv, on_evaluation=disk_full)  # the one validation, at 1024 steps
    err = capsys.readouterr().err
    newest = out / "checkpoints" / "ppo_768_steps.zip"
    assert stop.value.code == 1 and "Traceback" not in err and "stopped on an error" not in err
    assert err.endswith(
        f"train.py: error: cannot write {out}: No space left on device; {newest} is kept: "
        f"once there is room, python train.py --resume {out} goes on from it\n"
    )
    train.main(["--resume", str(out), "--timesteps", "1024", "--no-progress"])
    assert PPOAgent.load(out, best=False).model.num_timesteps == 1024
    # Full from the first file: nothing to resume from, and --out refuses the folder's
    # files, so the line says to remove it or to give another --out.
    import shutil

    fresh = tmp_path / "fresh"

    def full_at_once(path, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "write_text_atomic", full_at_once)
        with pytest.raises(SystemExit) as stop:
            train.main([*argv[:3], str(fresh), *argv[4:]])
    assert stop.value.code == 1 and capsys.readouterr().err.endswith(
        f"cannot write {fresh}: No space left on device; no model of {fresh} was saved "
        "yet: once there is room, remove it and train again, or train with another --out\n"
    )
    shutil.rmtree(fresh)
    assert (train.main([*argv[:3], str(fresh), *argv[4:]]) / "model.zip").is_file()


def test_a_resume_of_a_run_that_cannot_be_written_is_a_usage_error(
    tmp_path, short_config, capsys, monkeypatch
):
    """A run folder on a read-only disk (a colleague's, mounted so): before, the lock
    file's open ended in a traceback. Now a usage error, before any work."""
    import rail_env.files

    run = train_tiny(tmp_path / "run", short_config)
    before = sorted(p.name for p in run.iterdir())

    monkeypatch.setattr(rail_env.files, "tempfile", read_only_tempfile())
    res = call_main(capsys, train.main, "--resume", str(run), "--timesteps", "2048")
    assert res.returncode == 2
    assert f"train.py: error: --resume {run}: cannot write in it (Read-only file system)" in (
        res.stderr
    )
    assert sorted(p.name for p in run.iterdir()) == before  # no lock file left


def test_a_stop_that_lands_in_a_compiled_call_still_saves(tmp_path, short_config, monkeypatch):
    """A SIGTERM whose KeyboardInterrupt is raised inside a numba-compiled step comes out
    as the SystemError it caused ('returned a result with an exception set'): it was
    taken for an error, and nothing was saved. It is a stop: the model is saved, and the
    exit status is the signal's."""
    import os
    import time

    from stable_baselines3 import PPO

    def learn(self, *args, **kwargs):  # as numba's dispatcher turns the interrupt
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises here
        except KeyboardInterrupt as exc:
            raise SystemError("CPUDispatcher returned a result with an exception set") from exc
        raise AssertionError("no SIGTERM arrived")

    monkeypatch.setattr(PPO, "learn", learn)
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        train_tiny(run, short_config)
    assert stop.value.code == 128 + signal.SIGTERM
    assert PPOAgent.load(run, best=False).model.num_timesteps == 0
