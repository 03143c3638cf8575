"""RL Zoo runs: read by PPOAgent.load and evaluate.py --model as train.py's runs are.

The folder's args.yml and config.yml are the Zoo's own (tests/data/rl_zoo, written by
rl_zoo3 2.9.2); the model and statistics are made here as the Zoo saves them (SB3's
``save``), and the actions are checked against SB3's own VecNormalize and predict.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import gymnasium as gym
import pytest
import yaml
from conftest import assert_acts_as_sb3, call_main

import evaluate
import train
from agents.ppo import PPOAgent
from agents.zoo import normalize_kwargs, zoo_run
from rail_env.user_warnings import RailEnvWarning

ZOO_FILES = Path(__file__).parent / "data" / "rl_zoo"
ENV_KWARGS = {"placement": "secondary", "track": "mixed"}  # the fixture's --env-kwargs


def zoo_folder(tmp_path: Path, steps: int = 256, algo: str = "ppo") -> tuple[Path, object]:
    """``logs/<algo>/QuarterBogie-v0_1`` as the Zoo leaves it: the fixture's args.yml and
    config.yml (naming ``algo``), a model of ``steps`` steps (PPO's, or SAC's for
    ``algo="sac"``) and the VecNormalize it trained under."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    folder = tmp_path / "logs" / algo / "QuarterBogie-v0_1"
    params = folder / "QuarterBogie-v0"
    params.mkdir(parents=True)
    for name in ("args.yml", "config.yml"):
        shutil.copy(ZOO_FILES / name, params / name)
    if algo != "ppo":  # the Zoo's args.yml names the algorithm
        args = params / "args.yml"
        args.write_text(args.read_text().replace("    - ppo\n", f"    - {algo}\n", 1))
    kw = {**ENV_KWARGS, "episode_seconds": 1.0}
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("QuarterBogie-v0", **kw)] * 2))
    if algo == "sac":
        from stable_baselines3 import SAC

        model = SAC("MlpPolicy", venv, learning_starts=32, batch_size=32, seed=0, device="cpu")
    else:
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[]))  # no /tmp/SB3-<time> folder
    model.learn(steps)
    model.save(folder / "QuarterBogie-v0.zip")
    venv.save(str(params / "vecnormalize.pkl"))
    return folder, model


def test_the_zoo_s_own_files_are_read_safely():
    """The fixture's args.yml and config.yml (the Zoo's OrderedDict dumps) give the env,
    algorithm, budget and normalisation; Zoo's 'normalize' strings are read, not run."""
    run = zoo_run(ZOO_FILES)  # the params folder itself
    assert (run.algo, run.normalize, run.timesteps) == ("ppo", True, 4096)
    assert run.env_kwargs == {**ENV_KWARGS, "actuator": "ideal", "observation": "sensors"}
    sac = zoo_run(ZOO_FILES / "sac")  # normalize: true, and no track given
    assert (sac.algo, sac.normalize, sac.timesteps) == ("sac", True, 1500)
    assert sac.env_kwargs == {"placement": "both", "actuator": "lag", "observation": "sensors"}
    assert normalize_kwargs("{'norm_obs': False}", "c.yml") == {"norm_obs": False}
    for bad in ("__import__('os').system('true')", "dict(**x)", "[1, 2]", 3):
        with pytest.raises(ValueError, match="normalize"):
            normalize_kwargs(bad, "c.yml")


def test_a_zoo_run_acts_as_sb3_does_through_its_vecnormalize(tmp_path):
    from stable_baselines3 import PPO

    folder, _ = zoo_folder(tmp_path)
    params = folder / "QuarterBogie-v0"
    kw = {**ENV_KWARGS, "episode_seconds": 1.0}
    for given in (folder, params, folder / "QuarterBogie-v0.zip"):
        agent = PPOAgent.load(given, env=gym.make("QuarterBogie-v0", **ENV_KWARGS))
        assert agent.files == (folder / "QuarterBogie-v0.zip", params / "vecnormalize.pkl")
    model = PPO.load(folder / "QuarterBogie-v0.zip", device="cpu")
    assert_acts_as_sb3(agent, model, params / "vecnormalize.pkl", kw)
    with pytest.raises(ValueError, match="this PPO policy was trained for placement"):
        agent.check_env(gym.make("QuarterBogie-v0", placement="primary"))


def test_a_zoo_best_model_or_checkpoint_has_no_statistics_of_its_own(tmp_path):
    """The Zoo keeps the final model's vecnormalize.pkl alone: a best model of other steps
    is passed over for the final one with a warning, and refused if named; one of the
    final's steps, or a checkpoint with SB3's statistics beside it, is loaded."""
    from stable_baselines3 import PPO

    folder, model = zoo_folder(tmp_path)
    earlier = PPO.load(folder / "QuarterBogie-v0.zip", device="cpu")
    earlier.num_timesteps = 128
    earlier.save(folder / "best_model.zip")
    with pytest.warns(RailEnvWarning, match=r"best_model.zip \(128 steps\) has no normal"):
        agent = PPOAgent.load(folder)
    assert agent.files[0] == folder / "QuarterBogie-v0.zip"
    with pytest.raises(ValueError, match=r"evaluate .*QuarterBogie-v0.zip instead"):
        PPOAgent.load(folder / "best_model.zip")
    model.save(folder / "best_model.zip")  # found best at the end: the same steps
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert PPOAgent.load(folder).files[0] == folder / "best_model.zip"
    earlier.save(folder / "rl_model_128_steps.zip")
    with pytest.raises(ValueError, match="has no normalisation statistics of its own"):
        PPOAgent.load(folder / "rl_model_128_steps.zip")
    stats = folder / "QuarterBogie-v0" / "vecnormalize.pkl"
    shutil.copy(stats, folder / "rl_model_vecnormalize_128_steps.pkl")
    agent = PPOAgent.load(folder / "rl_model_128_steps.zip")
    assert agent.files == (
        folder / "rl_model_128_steps.zip",
        folder / "rl_model_vecnormalize_128_steps.pkl",
    )
    (folder / "QuarterBogie-v0.zip").unlink()  # a training still running, or killed
    (folder / "best_model.zip").unlink()
    with pytest.raises(ValueError, match="has no QuarterBogie-v0.zip.*let the training finish"):
        PPOAgent.load(folder)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"args": {"env": "Pendulum-v1"}}, "trained on env 'Pendulum-v1', not QuarterBogie-v0"),
        ({"args": {"algo": "dqn"}}, "algorithm 'dqn' cannot act in QuarterBogie-v0"),
        ({"args": {"env_kwargs": {"placement": "roof"}}}, "args.yml: its env arguments"),
        ({"config": {"frame_stack": 4}}, r"wrapped the env \(frame_stack\)"),
        ({"config": {"normalize": "eval('1')"}}, "normalize .* is not a dict of literals"),
    ],
)
def test_a_zoo_run_the_env_cannot_run_is_refused(tmp_path, edit, message):
    folder, _ = zoo_folder(tmp_path, steps=64)
    params = folder / "QuarterBogie-v0"
    for kind, changes in edit.items():
        path = params / f"{kind}.yml"
        data = _read(path)
        data.update(changes)
        path.write_text(yaml.safe_dump(data), encoding="utf-8")  # as a plain mapping too
    with pytest.raises(ValueError, match=message):
        PPOAgent.load(folder)


def _read(path: Path) -> dict:
    from agents.zoo import _read_yaml

    return _read_yaml(path)


def test_a_python_tag_other_than_the_zoo_s_is_not_run(tmp_path):
    folder, _ = zoo_folder(tmp_path, steps=64)
    args = folder / "QuarterBogie-v0" / "args.yml"
    args.write_text("!!python/object/apply:os.system ['true']\n", encoding="utf-8")
    with pytest.raises(ValueError, match="not a YAML file the RL Zoo writes"):
        PPOAgent.load(folder)


def test_a_key_given_twice_in_a_zoo_file_is_refused(tmp_path):
    """A pair added by hand to the Zoo's OrderedDict dump, or a key written twice in a
    plain mapping, was read as the later one, unsaid (the env of another run, say)."""
    folder, _ = zoo_folder(tmp_path, steps=64)
    args = folder / "QuarterBogie-v0" / "args.yml"
    dump = args.read_text(encoding="utf-8")
    assert dump.startswith("!!python/object/apply:collections.OrderedDict\n- - - algo\n")
    args.write_text(
        dump.replace("- - - algo\n    - ppo\n", "- - - algo\n    - ppo\n  - - algo\n    - sac\n"),
        encoding="utf-8",
    )
    with pytest.raises(
        ValueError, match="(?s)args.yml is not a YAML file.*gives the key 'algo' twice"
    ):
        PPOAgent.load(folder)
    args.write_text(dump.replace("- - - algo\n", "- - - [algo]\n"), encoding="utf-8")
    with pytest.raises(ValueError, match=r"key \['algo'\] that is not a name"):
        PPOAgent.load(folder)
    config = folder / "QuarterBogie-v0" / "config.yml"
    plain = yaml.safe_dump(_read(config))
    assert "\nn_envs: " in plain
    config.write_text(f"{plain}n_envs: 4\n", encoding="utf-8")
    args.write_text(dump, encoding="utf-8")
    with pytest.raises(
        ValueError, match="(?s)config.yml is not a YAML file.*'n_envs' a second time"
    ):
        PPOAgent.load(folder)


def test_evaluate_py_evaluates_a_zoo_run_and_says_it_stopped_short(tmp_path, capsys):
    folder, _ = zoo_folder(tmp_path)  # 256 of the fixture's 4096 steps
    out = tmp_path / "eval"
    result = call_main(
        capsys,
        evaluate.main,
        "--model",
        str(folder),
        "--episodes",
        "1",
        "--controllers",
        "passive,ppo",
        "--out",
        str(out),
        "--no-progress",
    )
    assert result.returncode == 0, result.stderr
    assert "at 256 of its 4,096 steps" in result.stderr
    assert "the RL Zoo's train -i" in result.stderr
    report = (out / "report.md").read_text(encoding="utf-8")
    assert f"PPO model: {folder / 'QuarterBogie-v0.zip'} (256 steps; statistics" in report
    resumed = call_main(capsys, train.main, "--resume", str(folder))
    assert resumed.returncode == 2
    assert "an RL Zoo log folder, which the Zoo continues" in resumed.stderr


def test_ppo_vs_baselines_scores_a_zoo_run(tmp_path, monkeypatch, capsys):
    """--runs takes a Zoo folder; with one run it gives no interval over training seeds
    (not a ± 0), and says the run was not timed."""
    import json
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import ppo_vs_baselines

    folder, _ = zoo_folder(tmp_path, steps=64)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["x", "--runs", str(folder), "--episodes", "1"])
    ppo_vs_baselines.main()
    out = capsys.readouterr().out
    assert "(1 run: no interval over training seeds)" in out and " ± " not in out
    assert "training: not timed" in out
    (written,) = (tmp_path / "runs").glob("ppo_vs_baselines-ideal-runs-QuarterBogie-v0_1-*.json")
    assert [r["run"] for r in json.loads(written.read_text())["secondary"]["ppo"]] == [str(folder)]


def test_ppo_vs_baselines_refuses_runs_of_two_algorithms(tmp_path, monkeypatch, capsys):
    """Runs of PPO and SAC would be pooled as the seeds of one policy: refused."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import ppo_vs_baselines

    ppo, _ = zoo_folder(tmp_path / "a", steps=64)
    sac, _ = zoo_folder(tmp_path / "b", steps=64, algo="sac")
    monkeypatch.setattr(sys, "argv", ["x", "--runs", str(ppo), str(sac)])
    with pytest.raises(SystemExit):
        ppo_vs_baselines.main()
    assert f"--runs must be of one algorithm, got {ppo} (ppo), {sac} (sac)" in (
        capsys.readouterr().err
    )


def test_the_zoo_hyperparameter_file_is_ppo_yml_s_default():
    """examples/rl_zoo_ppo.yml gives the Zoo the hyperparameters train.py trains with
    (ppo.yml's default case), in the Zoo's format: its strings read as the Zoo reads them."""
    from agents.ppo import load_hyperparams

    shipped = Path(__file__).resolve().parent.parent / "examples" / "rl_zoo_ppo.yml"
    (zoo,) = yaml.safe_load(shipped.read_text(encoding="utf-8")).values()
    zoo["normalize"] = normalize_kwargs(zoo["normalize"], "normalize")
    zoo["policy_kwargs"] = normalize_kwargs(zoo["policy_kwargs"], "policy_kwargs")
    for placement in ("secondary", "primary", "both"):  # the cases its comment names
        for actuator in ("ideal", "lag"):
            ours = load_hyperparams(placement, actuator)
            assert ours.pop("env") == {"track": "random", "observation": "sensors"}
            assert zoo == ours, (placement, actuator)
    assert zoo != {k: v for k, v in load_hyperparams("both", "hydraulic").items() if k != "env"}


def test_train_py_takes_a_zoo_hyperparameter_file(tmp_path, capsys):
    """A hyperparameter file of the Zoo's format (sections named by env ids; strings the
    Zoo evaluates, nn.ReLU among them) gives train.py its QuarterBogie-v0 section, over
    ppo.yml's default; the other envs' sections are left aside, and the Zoo's wrappers
    are refused."""
    from agents.ppo import load_hyperparams

    zoo = tmp_path / "zoo.yml"
    zoo.write_text(
        "CartPole-v1:\n  n_envs: 8\n  policy: 'CnnPolicy'\n"
        "QuarterBogie-v0:\n"
        "  n_envs: 2\n  n_steps: 64\n  batch_size: 64\n  n_epochs: 1\n"
        "  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        "  learning_rate: lin_3e-4\n"
        '  policy_kwargs: "dict(net_arch=dict(pi=[16], vf=[8]), activation_fn=nn.ReLU)"\n',
        encoding="utf-8",
    )
    hp = load_hyperparams("secondary", "ideal", zoo)
    assert hp["n_envs"] == 2 and hp["normalize"] == {
        "norm_obs": True,
        "norm_reward": False,
        "gamma": 0.99,  # ppo.yml's
    }
    assert hp["policy_kwargs"] == {
        "net_arch": {"pi": [16], "vf": [8]},
        "activation_fn": "ReLU",
        "log_std_init": -1.0,  # ppo.yml's
        "ortho_init": True,
    }
    out = tmp_path / "run"
    result = call_main(
        capsys,
        train.main,
        *("--placement", "secondary", "--config", str(zoo), "--out", str(out)),
        *("--timesteps", "128", "--eval-episodes", "1", "--evaluations", "1", "--no-progress"),
    )
    assert result.returncode == 0, result.stderr
    policy = PPOAgent.load(out).model.policy
    import torch

    assert policy.activation_fn is torch.nn.ReLU
    layers = policy.mlp_extractor.policy_net
    assert [m.out_features for m in layers if isinstance(m, torch.nn.Linear)] == [16]
    kept = yaml.safe_load((out / "config.yaml").read_text())["hyperparams"]["policy_kwargs"]
    assert kept["activation_fn"] == "ReLU"  # a name in the run's config, the class in the model
    zoo.write_text("QuarterBogie-v0:\n  env_wrapper: rl_zoo3.wrappers.TimeFeatureWrapper\n")
    with pytest.raises(ValueError, match=r"env_wrapper \(the RL Zoo's\) cannot be given"):
        load_hyperparams("secondary", "ideal", zoo)


def test_a_zoo_sac_run_is_evaluated_and_named_as_sac(tmp_path, capsys):
    """An RL Zoo SAC run: loaded as SAC, acting as SB3's SAC does through its statistics,
    and named SAC in evaluate.py's notes and last line (its rows are the ppo ones)."""
    from stable_baselines3 import SAC

    folder, _ = zoo_folder(tmp_path, steps=64, algo="sac")
    agent = PPOAgent.load(folder)
    assert agent.kind == "SAC"
    model = SAC.load(folder / "QuarterBogie-v0.zip", device="cpu")
    kw = {**ENV_KWARGS, "episode_seconds": 1.0}
    assert_acts_as_sb3(agent, model, folder / "QuarterBogie-v0" / "vecnormalize.pkl", kw)
    out = tmp_path / "eval"
    argv = ["--model", str(folder), "--episodes", "1", "--controllers", "pid,ppo"]
    result = call_main(capsys, evaluate.main, *argv, "--out", str(out), "--no-figures")
    assert result.returncode == 0, result.stderr
    assert "SAC model (its rows are named ppo): " in (out / "report.md").read_text()
    assert result.stdout.splitlines()[-1].startswith("held-out random tracks: SAC a_w ")


def test_a_folder_of_runs_names_them(tmp_path):
    """The Zoo's logs/ppo (or a runs/ of train.py's) given for one run: the error names
    the runs it holds."""
    folder, _ = zoo_folder(tmp_path, steps=64)
    with pytest.raises(ValueError, match=f"it holds the runs {folder}$"):
        PPOAgent.load(folder.parent)


def test_evaluate_py_puts_another_learned_policy_beside_the_model(tmp_path, capsys):
    """--also: a Zoo SAC run beside a PPO run, on the same tracks: its rows (sac) are
    those it gets evaluated alone as --model, and a run of another env, no --model, or
    the same run twice are usage errors."""
    import json

    ppo, _ = zoo_folder(tmp_path / "a", steps=64)
    sac, _ = zoo_folder(tmp_path / "b", steps=64, algo="sac")
    tiny = ["--episodes", "1", "--controllers", "pid,ppo", "--no-figures", "--no-progress"]
    x, y = tmp_path / "x", tmp_path / "y"
    both = call_main(
        capsys, evaluate.main, "--model", str(ppo), "--also", str(sac), *tiny, "--out", str(x)
    )
    assert both.returncode == 0, both.stderr
    alone = call_main(capsys, evaluate.main, "--model", str(sac), *tiny, "--out", str(y))
    assert alone.returncode == 0, alone.stderr

    def rows(folder: Path) -> dict[str, list]:  # metrics.json's rows, by controller
        out: dict[str, list] = {}
        for row in json.loads((folder / "metrics.json").read_text())["rows"]:
            out.setdefault(row.pop("controller"), []).append(row)
        return out

    together, by_itself = rows(x), rows(y)
    assert set(together) == {"pid", "ppo", "sac"}
    assert together["sac"] == by_itself["ppo"] and together["pid"] == by_itself["pid"]
    assert "sac: SAC model: " in (x / "report.md").read_text()
    assert both.stdout.splitlines()[-1].startswith("held-out random tracks: SAC (sac) a_w")
    other = tmp_path / "c" / "logs" / "ppo" / "QuarterBogie-v0_1"
    shutil.copytree(ppo, other)
    args = other / "QuarterBogie-v0" / "args.yml"
    args.write_text(args.read_text().replace("placement: secondary", "placement: both"))
    for argv, message in (
        (["--model", str(ppo), "--also", str(other)], "was trained for both/ideal, the --model"),
        (["--placement", "secondary", "--also", str(sac)], "give --model RUN too"),
        (["--model", str(ppo), "--also", str(ppo)], "names the --model run (or another"),
    ):
        refused = call_main(capsys, evaluate.main, *argv, *tiny)
        assert refused.returncode == 2 and message in refused.stderr, refused.stderr


def test_a_zoo_run_s_relative_profile_is_the_one_in_the_folder_the_zoo_ran_in(
    tmp_path, monkeypatch, capsys
):
    """The Zoo keeps ``--env-kwargs track:"'section.csv'"`` as typed, relative to the
    folder it ran in (``logs/`` is in it): read from anywhere, it names that folder's
    file, so evaluate.py says that file's rows are on the run's training track."""
    folder, _ = zoo_folder(tmp_path, steps=64)
    args = folder / "QuarterBogie-v0" / "args.yml"
    args.write_text(args.read_text().replace("track: mixed", "track: section.csv", 1))
    x = [i * 0.5 for i in range(241)]  # 120 m
    section = tmp_path / "section.csv"
    section.write_text("distance,level\n" + "".join(f"{d},{0.001 * (d % 7)}\n" for d in x))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert zoo_run(folder).env_kwargs["track"] == str(section.resolve())
    moved = tmp_path / "moved"
    shutil.copytree(folder, moved)  # out of logs/ppo/: its own folder is the guess
    assert zoo_run(moved).env_kwargs["track"] == str((moved / "section.csv").resolve())
    tiny = ["--episodes", "1", "--controllers", "ppo", "--no-figures", "--no-progress"]
    result = call_main(
        capsys,
        evaluate.main,
        "--model",
        str(folder),
        "--profile",
        str(section),
        *tiny,
        "--out",
        str(tmp_path / "eval"),
    )
    assert result.returncode == 0, result.stderr
    report = (tmp_path / "eval" / "report.md").read_text()
    assert f"PPO trained on {section}: its rows on that profile are on its training" in report
