"""PPO agents: training runs in Zoo-style folders, and loading them back for inference.

A run folder holds ``model.zip`` and ``vecnormalize.pkl`` (its observation/reward
statistics), ``best_model.zip`` (best on validation tracks) and
``best_vecnormalize.pkl`` (the statistics it was validated with), ``config.yaml``
(everything needed to rebuild the env and continue), ``command.txt``, ``monitor.csv``
(each training episode's return, length and a_w), ``evaluations.npz`` (each validation
episode's return and a_w), ``validation_reference.json`` (the tuned PID on the
validation tracks), ``learning_curve.png``, ``checkpoints/`` (``ppo_<N>_steps.zip``
with ``ppo_vecnormalize_<N>_steps.pkl``) and ``tb/`` (TensorBoard). Files are written
to a temporary name and renamed, so an interrupted run never leaves half a file
(``monitor.csv``, which SB3 appends to, excepted), and a model and its statistics are
renamed together, so it never leaves a model beside another model's statistics.
:class:`PPOAgent` loads the RL Zoo's log folders too (:mod:`agents.zoo`).
"""

from __future__ import annotations

import contextlib
import copy
import math
import pickle
import re
import zipfile
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from agents.yaml_files import UniqueKeyLoader
from agents.zoo import ZooRun, is_zoo_run, zoo_run, zoo_section
from rail_env.actuators import ACTUATORS
from rail_env.envs.core import BogieBatch, EnvConfig
from rail_env.files import atomic_path, folder_locked, interrupts_deferred, read_user_text
from rail_env.model import PLACEMENTS
from rail_env.params import is_number, near_names
from rail_env.scenarios import is_profile
from rail_env.user_warnings import warn_user

if TYPE_CHECKING:
    from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv

# Validation tracks for model selection during training: training seeds, but a block no
# training env starts from; final evaluation uses rail_env.scenarios.eval_seeds.
VALIDATION_SEED = 900_000
PPO_KEYS = {
    "policy",
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "gamma",
    "gae_lambda",
    "clip_range",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "use_sde",
    "sde_sample_freq",
    "target_kl",
    "policy_kwargs",
}
RUN_KEYS = {"n_timesteps", "n_envs", "normalize", "env"}
SCHEDULED_KEYS = ("learning_rate", "clip_range")  # may be "lin_<start>", as in the Zoo
MERGED_KEYS = ("env", "policy_kwargs", "normalize")  # mappings a later section adds to
# torch.nn's activations that policy_kwargs' activation_fn may name (as the Zoo's nn.ReLU)
ACTIVATIONS = ("Tanh", "ReLU", "LeakyReLU", "ELU", "SELU", "SiLU", "GELU", "Sigmoid")


def linear_schedule(start: float) -> Any:
    """SB3's schedule falling linearly from ``start`` to 0 over the training run.

    Examples
    --------
    >>> from agents.ppo import linear_schedule
    >>> schedule = linear_schedule(3e-4)
    >>> schedule(1.0), schedule(0.0)
    (0.0003, 0.0)
    """
    from stable_baselines3.common.utils import LinearSchedule

    return LinearSchedule(start, 0.0, 1.0)


def resolve_schedules(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """``hyperparams`` as PPO takes them: ``"lin_<start>"`` values of
    :data:`SCHEDULED_KEYS` made schedules (ValueError naming a malformed one), and a
    ``policy_kwargs`` ``activation_fn`` named in :data:`ACTIVATIONS` made torch.nn's
    class (a file can name a class, not hold it).

    Examples
    --------
    >>> from agents.ppo import resolve_schedules
    >>> resolve_schedules({"policy_kwargs": {"activation_fn": "ReLU"}})["policy_kwargs"]
    {'activation_fn': <class 'torch.nn.modules.activation.ReLU'>}
    """
    out = dict(hyperparams)
    activation = (out.get("policy_kwargs") or {}).get("activation_fn")
    if isinstance(activation, str) and activation in ACTIVATIONS:
        import torch

        out["policy_kwargs"] = {
            **out["policy_kwargs"],
            "activation_fn": getattr(torch.nn, activation),
        }
    for key in SCHEDULED_KEYS:
        value = out.get(key)
        if isinstance(value, str):
            try:
                if not value.startswith("lin_"):
                    raise ValueError
                start = float(value[4:])
                if not (math.isfinite(start) and start > 0):
                    raise ValueError
            except ValueError:
                raise ValueError(
                    f"{key} must be a number > 0 or 'lin_<start>' (a linear decay from start "
                    f"> 0 to 0), got {value!r}"
                ) from None
            out[key] = linear_schedule(start)
    return out


class HyperparameterLoader(UniqueKeyLoader):
    r""":class:`UniqueKeyLoader`, reading ``3e-4`` and ``2e6`` as numbers, as YAML 1.2 does
    (PyYAML follows YAML 1.1, where a float needs a dot: ``3e-4`` was the text "3e-4").

    Examples
    --------
    >>> import yaml
    >>> from agents.ppo import HyperparameterLoader
    >>> text = "{learning_rate: 3e-4, n_timesteps: 2e6, policy: MlpPolicy}"
    >>> yaml.load(text, HyperparameterLoader)
    {'learning_rate': 0.0003, 'n_timesteps': 2000000.0, 'policy': 'MlpPolicy'}
    """


HyperparameterLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _count(value: Any, least: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= least


def _at_least(least: int, why: str = "") -> tuple[Callable[[Any], bool], str]:
    return (lambda v: _count(v, least)), f"an integer >= {least}{why}"


def _layers(value: Any) -> bool:
    return isinstance(value, list) and all(_count(n, 1) for n in value)  # []: linear


BOOLEAN: tuple[Callable[[Any], bool], str] = (lambda v: isinstance(v, bool), "true or false")
RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "n_envs": _at_least(1),
    "n_steps": _at_least(1),
    "n_epochs": _at_least(1),
    "n_timesteps": _at_least(1),
    "batch_size": _at_least(2, " (advantages are normalised per batch)"),
    "gamma": (lambda v: is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
    "gae_lambda": (lambda v: is_number(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "learning_rate": (lambda v: isinstance(v, str) or (is_number(v) and v > 0), "a number > 0"),
    "clip_range": (lambda v: isinstance(v, str) or (is_number(v) and v > 0), "a number > 0"),
    "ent_coef": (lambda v: is_number(v) and v >= 0, "a finite number >= 0"),
    "vf_coef": (lambda v: is_number(v) and v >= 0, "a finite number >= 0"),
    "max_grad_norm": (lambda v: is_number(v) and v > 0, "a finite number > 0"),
    "target_kl": (lambda v: v is None or (is_number(v) and v > 0), "null or a number > 0"),
    "use_sde": BOOLEAN,
    "sde_sample_freq": _at_least(-1),
    "policy": (lambda v: v == "MlpPolicy", "'MlpPolicy' (the observation is a flat vector)"),
    "normalize": (lambda v: isinstance(v, bool | dict), "true, false or a mapping of options"),
    "policy_kwargs": (lambda v: isinstance(v, dict), "a mapping"),
}
COUNT_KEYS = tuple(k for k, (_, what) in RANGES.items() if what.startswith("an integer"))
# The policy's and VecNormalize's arguments a YAML file can give (a class cannot be
# written in it: an activation function is named), and what each may be.
POLICY_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "activation_fn": (
        lambda v: v in ACTIVATIONS,
        f"the name of one of torch.nn's activations {list(ACTIVATIONS)} (PPO's default: Tanh)",
    ),
    "net_arch": (
        lambda v: (
            _layers(v)
            or (isinstance(v, dict) and set(v) == {"pi", "vf"} and all(map(_layers, v.values())))
        ),
        "a list of layer widths >= 1 ([]: none), or {pi: [...], vf: [...]}",
    ),
    "log_std_init": (is_number, "a finite number"),
    "optimizer_kwargs": (lambda v: isinstance(v, dict), "a mapping"),
    **dict.fromkeys(
        ("ortho_init", "full_std", "use_expln", "squash_output", "share_features_extractor"),
        BOOLEAN,
    ),
}
NORMALIZE_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "gamma": (lambda v: is_number(v) and 0 < v <= 1, "a number in (0, 1]"),
    "clip_obs": (lambda v: is_number(v) and v > 0, "a finite number > 0"),
    "clip_reward": (lambda v: is_number(v) and v > 0, "a finite number > 0"),
    "epsilon": (lambda v: is_number(v) and v > 0, "a finite number > 0"),
    "norm_obs": BOOLEAN,
    "norm_reward": BOOLEAN,
}


def check_hyperparams(hp: dict[str, Any], shown: str = "agents/hyperparams/ppo.yml") -> None:
    """ValueError naming the key, its value and what is valid, for a value that PPO
    would refuse with a traceback, or take and then train on nonsense (zero epochs,
    a discount above 1, NaN losses). ``shown`` names the file in the message.

    Examples
    --------
    >>> from agents.ppo import check_hyperparams
    >>> check_hyperparams({"n_epochs": 0, "gamma": 0.99}, "my.yml")
    Traceback (most recent call last):
    ...
    ValueError: hyperparameter file my.yml: n_epochs must be an integer >= 1, got 0
    """

    def check(where: str, table: dict[str, Any], ranges: dict[str, Any], closed: bool) -> None:
        unknown = sorted(set(table) - set(ranges)) if closed else []
        if unknown:
            raise ValueError(
                f"hyperparameter file {shown}: unknown {where} option(s) {unknown}; valid: "
                f"{sorted(ranges)}"
            )
        prefix = f"{where}." if where else ""
        for key, (valid, what) in ranges.items():
            if key in table and not valid(table[key]):
                raise ValueError(
                    f"hyperparameter file {shown}: {prefix}{key} must be {what}, got {table[key]!r}"
                )

    check("", hp, RANGES, closed=False)  # load_hyperparams names unknown keys
    check("policy_kwargs", hp.get("policy_kwargs") or {}, POLICY_RANGES, closed=True)
    if isinstance(hp.get("normalize"), dict):  # VecNormalize's options
        check("normalize", hp["normalize"], NORMALIZE_RANGES, closed=True)


def _read_table(path: str | Path | None) -> dict[str, Any]:
    """The sections of a hyperparameter file (the shipped ``ppo.yml`` if ``path`` is None)."""
    name = str(path) if path is not None else "agents/hyperparams/ppo.yml"
    if path is None:
        text = (resources.files("agents") / "hyperparams" / "ppo.yml").read_text(encoding="utf-8")
    else:
        try:
            text = read_user_text(Path(path))
        except OSError as exc:
            raise ValueError(f"cannot read hyperparameter file {path}: {exc.strerror}") from None
        except ValueError as exc:
            raise ValueError(
                f"hyperparameter file {path} is {exc}; save it as UTF-8 (or UTF-16 with its "
                "byte-order mark)"
            ) from None
    try:
        table = yaml.load(text, HyperparameterLoader) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter file {name} is not valid YAML: {exc}") from None
    if not isinstance(table, dict):
        raise ValueError(f"hyperparameter file {name} must hold a mapping of sections")
    table = zoo_section(table, name) or table  # a file of the RL Zoo's, keyed by env id
    sections = ["default", *PLACEMENTS, *(f"{p}-{a}" for p in PLACEMENTS for a in ACTUATORS)]
    unknown = sorted(str(key) for key in set(table) - set(sections))
    if unknown:
        raise ValueError(
            f"hyperparameter file {name}: unknown section(s) {unknown}"
            f"{near_names(unknown, sections)}; valid sections: "
            f"{sections} (each a mapping of PPO's arguments, n_envs, n_timesteps, "
            "normalize and env)"
        )
    for key, section in table.items():
        if section is not None and not isinstance(section, dict):
            raise ValueError(
                f"hyperparameter file {name}: section {key!r} must be a mapping, got {section!r}"
            )
    return table


def load_hyperparams(placement: str, actuator: str, path: str | Path | None = None) -> dict:
    """The resolved hyperparameters of a case.

    Sections apply in the order ``default``, ``<placement>``, ``<placement>-<actuator>``,
    the later winning; the mappings ``env`` (QuarterBogie-v0's arguments),
    ``policy_kwargs`` and ``normalize`` merge key by key. A file at ``path`` overrides
    the shipped ``agents/hyperparams/ppo.yml``: its keys, from any of its sections, win
    over the shipped file's, and what it leaves out stays as shipped. A file in the RL
    Zoo's format (sections named by env ids) gives its QuarterBogie-v0 section as a
    ``default`` section (:func:`agents.zoo.zoo_section`). Unknown sections or keys raise
    ValueError naming the valid ones.

    Examples
    --------
    >>> from agents.ppo import load_hyperparams
    >>> hp = load_hyperparams("both", "hydraulic")
    >>> hp["n_envs"], hp["env"]["track"]
    (8, 'random')
    """
    layers = [_read_table(None)] + ([_read_table(path)] if path is not None else [])
    applying = ("default", placement, f"{placement}-{actuator}")
    if path is not None and not any(layers[1].get(key) for key in applying):
        held = sorted(key for key, section in layers[1].items() if section)
        warn_user(
            f"hyperparameter file {path} sets nothing for {placement}-{actuator} ("
            + (f"its sections {held} are for other cases" if held else "it holds no settings")
            + f"; those that apply: {list(applying)}): the shipped settings stand"
        )
    resolved: dict[str, Any] = {}
    for table in layers:
        for key in applying:
            for name, value in (table.get(key) or {}).items():
                earlier = resolved.get(name)
                if name in MERGED_KEYS and isinstance(value, dict) and isinstance(earlier, dict):
                    # a file giving policy_kwargs: {log_std_init: -2} keeps net_arch
                    resolved[name] = {**earlier, **value}
                else:
                    resolved[name] = value
    resolve_schedules(resolved)  # a malformed schedule fails here, before any training
    shown = str(path or "agents/hyperparams/ppo.yml")
    unknown = sorted(set(resolved) - PPO_KEYS - RUN_KEYS)
    if unknown:
        raise ValueError(
            f"hyperparameter file {shown}: unknown hyperparameter(s) {unknown}"
            f"{near_names(unknown, PPO_KEYS | RUN_KEYS)}; valid: {sorted(PPO_KEYS | RUN_KEYS)}"
        )
    for key in COUNT_KEYS:  # 2e6 steps, say: a whole number written as a float
        value = resolved.get(key)
        if isinstance(value, float) and value.is_integer():
            resolved[key] = int(value)
    check_hyperparams(resolved, shown)
    case = {"placement": placement, "actuator": actuator}
    for name, value in case.items():  # they pick the sections: an env may not change them
        given = resolved.get("env", {}).get(name, value)
        if given != value:
            raise ValueError(
                f"hyperparameter file {shown}: its env sets {name}={given!r}, but the case is "
                f"{name} {value!r} (which also picks the file's sections); remove {name} "
                f"from env, or ask for {name} {given!r}"
            )
    return resolved


def make_vec_env(env_kwargs: dict[str, Any], n_envs: int, seed: int) -> QuarterBogieSB3VecEnv:
    """The batched SB3 env (one NumPy batch; no subprocesses: this env is cheap), without
    the per-step physical infos, which training does not read."""
    from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv

    return QuarterBogieSB3VecEnv(num_envs=n_envs, seed=seed, step_infos=False, **env_kwargs)


def stats_path(model_path: Path) -> Path:
    """Where the normalisation statistics saved with the model ``model_path`` go.

    SB3's names: ``model.zip`` → ``vecnormalize.pkl``, ``best_model.zip`` →
    ``best_vecnormalize.pkl``, the checkpoint ``ppo_<N>_steps.zip`` →
    ``ppo_vecnormalize_<N>_steps.pkl``.

    Examples
    --------
    >>> from pathlib import Path
    >>> from agents.ppo import stats_path
    >>> stats_path(Path("run/best_model.zip")).name
    'best_vecnormalize.pkl'
    >>> stats_path(Path("run/checkpoints/ppo_400000_steps.zip")).name
    'ppo_vecnormalize_400000_steps.pkl'
    """
    stem = model_path.stem
    checkpoint = re.fullmatch(r"(.+)_(\d+)_steps", stem)
    if checkpoint:
        name = f"{checkpoint[1]}_vecnormalize_{checkpoint[2]}_steps.pkl"
    elif stem == "model":
        name = "vecnormalize.pkl"
    else:
        name = f"{stem.removesuffix('_model')}_vecnormalize.pkl"
    return model_path.with_name(name)


def checkpoint_steps(path: Path) -> int | None:
    """The steps in the name of a checkpoint (``ppo_<N>_steps.zip``), or None.

    Examples
    --------
    >>> from pathlib import Path
    >>> from agents.ppo import checkpoint_steps
    >>> checkpoint_steps(Path("run/checkpoints/ppo_400000_steps.zip"))
    400000
    >>> checkpoint_steps(Path("run/model.zip")) is None
    True
    """
    prefix, suffix = "ppo_", "_steps.zip"
    middle = path.name[len(prefix) : -len(suffix)]
    ok = path.name.startswith(prefix) and path.name.endswith(suffix) and middle.isdigit()
    return int(middle) if ok else None


def newest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint of ``run_dir`` furthest on (``checkpoints/ppo_<N>_steps.zip``), or None."""
    found = [
        (steps, path)
        for path in (run_dir / "checkpoints").glob("ppo_*_steps.zip")
        if (steps := checkpoint_steps(path)) is not None
    ]
    return max(found)[1] if found else None


def save_model_and_stats(model: Any, venv: Any, model_path: Path) -> None:
    """``model_path`` and, if ``venv`` normalises, its statistics at :func:`stats_path`.

    Both are written to temporary names and renamed one after the other with Ctrl-C
    held off, so an interruption leaves the old pair or the new one, never a mix; and
    with the folder locked (:func:`~rail_env.files.folder_locked`), so a
    :meth:`PPOAgent.load` of the pair while a training runs reads one pair, not the
    model of one and the statistics of the next.
    """
    normalizer = _find_vecnormalize(venv)
    folder = model_path.parent
    with interrupts_deferred(), folder_locked(folder), contextlib.ExitStack() as renames:
        tmp = renames.enter_context(atomic_path(model_path))
        model.save(tmp)
        if normalizer is not None:
            normalizer.save(renames.enter_context(atomic_path(stats_path(model_path))))


def _find_vecnormalize(venv: Any) -> Any:
    from stable_baselines3.common.vec_env import VecNormalize

    while venv is not None:
        if isinstance(venv, VecNormalize):
            return venv
        venv = getattr(venv, "venv", None)
    return None


def run_files(path: str | Path, best: bool = True) -> tuple[Path, Path, dict[str, Any]]:
    """The run folder and the model file that ``path`` names, and the run's config.

    ``path`` is a run folder (its ``best_model.zip`` if ``best`` and there is one, else
    its ``model.zip``) or a ``.zip`` in it or in its ``checkpoints/``; or an RL Zoo log
    folder, or a ``.zip`` in one, whose config is :meth:`agents.zoo.ZooRun.config`.
    ValueError if there is no such file or no run folder around it.
    """
    path = Path(path)
    if is_zoo_run(path) and not (path / "config.yaml").is_file():
        zoo = zoo_run(path)
        return zoo.folder, zoo.model_file(path, best), zoo.config()
    if path.suffix != ".zip":
        config = read_config(path)  # a clear error if it is not a run folder
        model_path = path / ("best_model.zip" if best else "model.zip")
        if not model_path.is_file():
            model_path = path / "model.zip"
        if not model_path.is_file():
            newest = newest_checkpoint(path)
            if newest is not None:  # killed before it could save, say
                raise ValueError(
                    f"{path} has no model.zip (it stopped before it saved one): name its "
                    f"newest checkpoint, {newest}, or resume it (python train.py --resume "
                    f"{path})"
                )
            raise ValueError(f"{path} has no model.zip: train it first")
        return path, model_path, config
    if not path.is_file():
        raise ValueError(f"model file {path} does not exist")
    run_dir = path.parent
    if run_dir.name == "checkpoints" and not (run_dir / "config.yaml").is_file():
        run_dir = run_dir.parent
    if not (run_dir / "config.yaml").exists():  # a model saved by the user's own SB3 code
        raise ValueError(
            f"{path} is not in a run folder (one train.py made, with its config.yaml): a "
            "model saved otherwise keeps no env arguments or normalisation beside it. Load "
            "it with SB3 (PPO.load) and give it, with the env arguments it was trained on "
            "(and its VecNormalize statistics: PPOAgent.from_model), to "
            "agents.evaluation.evaluate (README: Controllers and trained runs in your own "
            "code)"
        )
    return run_dir, path, read_config(run_dir)


def trained_steps(model_path: str | Path) -> int:
    """The steps a saved SB3 model was trained for (its ``num_timesteps``), read from the
    zip's ``data`` record without loading the policy; ValueError if it cannot be read.

    A run interrupted with Ctrl-C saves its ``model.zip`` too: compare this with the
    config's ``timesteps`` to tell a finished run from an interrupted one.
    """
    import json

    try:
        with zipfile.ZipFile(model_path) as archive:
            steps = json.loads(archive.read("data"))["num_timesteps"]
    except (OSError, KeyError, ValueError, TypeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{model_path}: not a readable SB3 model ({exc})") from None
    if not isinstance(steps, int):
        raise ValueError(f"{model_path}: its num_timesteps is not a count ({steps!r})")
    return steps


def read_config(run_dir: str | Path) -> dict[str, Any]:
    run_dir = Path(run_dir)
    path = run_dir / "config.yaml"
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(
            f"{run_dir} is a file, not a run folder (a folder train.py made, or a .zip in it)"
        )
    if not run_dir.is_dir():
        raise ValueError(f"run folder {run_dir} does not exist")
    if not path.is_file() and is_zoo_run(run_dir):
        raise ValueError(
            f"{run_dir} is an RL Zoo log folder, not a run folder of train.py (with its "
            "config.yaml): evaluate.py --model and PPOAgent.load read both, but only the "
            "Zoo continues its own (train -i)"
        )
    if not path.is_file():
        runs = sorted(p.parent for p in run_dir.glob("*/config.yaml"))
        runs += sorted(p.parent.parent for p in run_dir.glob("*/*/args.yml"))  # the Zoo's
        inside = f"; it holds the runs {', '.join(map(str, runs[:5]))}" if runs else ""
        more = f", and {len(runs) - 5} more" if len(runs) > 5 else ""
        raise ValueError(f"{run_dir} is not a run folder: it has no config.yaml{inside}{more}")
    try:
        config = yaml.load(path.read_text(encoding="utf-8"), UniqueKeyLoader)
    except OSError as exc:  # another user's run, say
        raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:  # a damaged file: train.py writes UTF-8
        raise ValueError(
            f"{path} is not UTF-8 text ({exc.reason} at byte {exc.start}; train.py writes it)"
        ) from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML (train.py writes it): {exc}") from None
    if not isinstance(config, dict) or not isinstance(config.get("env"), dict):
        raise ValueError(
            f"{path} is not a run's configuration: it needs the mapping 'env' (the env's "
            f"arguments) that train.py writes, got {type(config).__name__}"
            + (f" with keys {sorted(config)}" if isinstance(config, dict) else "")
        )
    return config


def _legacy_best(model: Any, model_path: Path, asked: Path, device: str) -> tuple[Any, Path, Path]:
    """The model and statistics to use for a ``best_model.zip`` whose statistics were not
    kept (runs trained before they were). If no training step followed its save, the
    final statistics are its own; otherwise the final model is used, with a warning,
    unless the best model was asked for by name (ValueError)."""
    from stable_baselines3.common.save_util import load_from_zip_file

    final = model_path.with_name("model.zip")
    if model_path.name != "best_model.zip" or not final.is_file():
        raise ValueError(
            f"{model_path}: its normalisation statistics {stats_path(model_path)} are missing"
        )
    data, _, _ = load_from_zip_file(final, device=device, load_data=True)
    final_steps = int((data or {}).get("num_timesteps", -1))
    if final_steps == model.num_timesteps:
        return model, model_path, final.with_name("vecnormalize.pkl")
    message = (
        f"{model_path} was saved without its normalisation statistics (trained before "
        f"they were kept), at {model.num_timesteps} steps; the final ones are of "
        f"{final_steps} steps"
    )
    if asked.suffix == ".zip":
        raise ValueError(f"{message}; load the run's model.zip instead")
    warn_user(f"{message}: using the final model.zip")
    return load_ppo(final, device=device), final, final.with_name("vecnormalize.pkl")


def _zoo_stats(
    model: Any, model_path: Path, asked: Path, zoo: ZooRun, device: str
) -> tuple[Any, Path, Path]:
    """The model and statistics to use for ``model_path`` of the RL Zoo run ``zoo``,
    which keeps the final model's statistics alone (:meth:`~agents.zoo.ZooRun.stats_of`).
    A model saved as many steps in as the final one has them too; for another, the final
    model is used, with a warning, unless it was asked for by name (ValueError)."""
    stats = zoo.stats_of(model_path)
    if stats is not None:
        if not stats.is_file():
            raise ValueError(
                f"{model_path}: its normalisation statistics {stats} are missing (the run "
                "trained under VecNormalize: normalize in its config.yml)"
            )
        return model, model_path, stats
    final = zoo.final_model
    if not final.is_file():
        raise ValueError(
            f"{model_path}: the run has no {final.name}, whose statistics "
            f"{zoo.stats.name} are the only ones the RL Zoo keeps"
        )
    final_steps = trained_steps(final)
    if final_steps == model.num_timesteps:
        return model, model_path, zoo.stats
    message = (
        f"({model.num_timesteps:,} steps) has no normalisation statistics of its own: the RL "
        f"Zoo keeps one {zoo.stats.name}, that of the final {final.name} ({final_steps:,} steps)"
    )
    if asked.suffix == ".zip":
        raise ValueError(f"{model_path} {message}; evaluate {final} instead")
    warn_user(f"{model_path.name} {message}: using the final {final.name}")
    return load_ppo(final, zoo.algorithm, device=device), final, zoo.stats


# What pickle's opcodes raise on a damaged file's bytes.
UNPICKLING_ERRORS = (
    pickle.UnpicklingError,
    EOFError,
    AttributeError,
    ImportError,
    IndexError,
    KeyError,
    TypeError,
    ValueError,
)


def unreadable_stats(stats: Path, exc: BaseException) -> str:
    """What to say of statistics ``stats`` that could not be unpickled."""
    return (
        f"{stats}: not readable normalisation statistics ({type(exc).__name__}: {exc}); "
        "train.py writes them beside each model"
    )


def load_ppo(model_path: Path, algorithm: type | None = None, **kwargs: Any) -> Any:
    """``algorithm.load(model_path, **kwargs)``, PPO's unless another SB3 class is given
    (an RL Zoo run's); ValueError naming the file if it is not a readable model of it
    (SB3 asserts on a zip without its data)."""
    from stable_baselines3 import PPO

    cls: Any = algorithm or PPO
    try:
        return cls.load(model_path, **kwargs)
    except (AssertionError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        reason = str(exc).removeprefix("Error: ")  # SB3's ValueError begins "Error: "
        raise ValueError(
            f"{model_path}: not a readable SB3 {cls.__name__} model "
            f"({type(exc).__name__}: {reason}); "
            + ("train.py writes them" if cls is PPO else "the RL Zoo wrote it")
        ) from None


def _read_normalizer(
    stats: Path | Any, model_path: Path | str, shape: tuple[int, ...] | None
) -> Any:
    """The ``VecNormalize`` pickled in ``stats`` (or ``stats`` itself, if not a path),
    checked to be statistics of observations of the policy's ``shape``; ValueError naming
    the file if it is not."""
    if isinstance(stats, str | Path):
        stats = Path(stats)
        try:
            with stats.open("rb") as handle:
                normalizer = pickle.load(handle)
        except UNPICKLING_ERRORS as exc:
            raise ValueError(unreadable_stats(stats, exc)) from None
    else:
        normalizer, stats = stats, f"the {type(stats).__name__} given"
    model_name = model_path.name if isinstance(model_path, Path) else model_path
    # Its own attributes only: an unpickled VecNormalize has no venv, and SB3's
    # __getattr__ for one it lacks (obs_rms, with norm_obs false) recurses without end.
    own = getattr(normalizer, "__dict__", {})
    if not isinstance(own.get("clip_obs"), float | int) or not isinstance(
        own.get("norm_obs"), bool
    ):
        raise ValueError(
            f"{stats}: not a VecNormalize's statistics (got a {type(normalizer).__name__})"
        )
    if not own["norm_obs"]:  # rewards alone were normalised: the policy saw raw observations
        return normalizer
    mean = getattr(own.get("obs_rms"), "mean", None)
    if not isinstance(mean, np.ndarray):
        raise ValueError(
            f"{stats}: a VecNormalize without observation statistics, though it normalised "
            "observations (norm_obs)"
        )
    if mean.shape != shape:
        raise ValueError(
            f"{stats}: statistics of observations of shape {mean.shape}, but the policy "
            f"{model_name} takes shape {shape}: they are another run's"
        )
    return normalizer


def _observation_stats(normalizer: Any) -> tuple[NDArray | None, NDArray | None, float, float]:
    """PPOAgent's ``obs_rms_mean, obs_rms_var, clip_obs, epsilon`` from a checked
    VecNormalize (:func:`_read_normalizer`), or None for a policy of raw observations
    (none given, or one that normalised rewards alone)."""
    if normalizer is None or not normalizer.norm_obs:
        return None, None, 10.0, 1e-8
    rms = normalizer.obs_rms
    return rms.mean, rms.var, normalizer.clip_obs, normalizer.epsilon


class PPOAgent:
    """A trained PPO policy with its normalisation, behind the controllers' ``predict``.

    Load with :meth:`load`; the env it was trained on is in :attr:`env_kwargs`.

    Parameters
    ----------
    model
        The SB3 PPO model.
    obs_rms_mean, obs_rms_var : ndarray or None
        VecNormalize observation statistics (None if the run did not normalise).
    clip_obs, epsilon : float
        VecNormalize's clipping and epsilon.
    env_kwargs : dict
        QuarterBogie-v0 arguments of the run.
    """

    name = "ppo"

    def __init__(
        self,
        model: Any,
        obs_rms_mean: NDArray | None,
        obs_rms_var: NDArray | None,
        clip_obs: float,
        epsilon: float,
        env_kwargs: dict[str, Any],
    ) -> None:
        self.model = model
        self.kind = type(model).__name__  # in messages: PPO, or SAC from from_model
        self.mean, self.var = obs_rms_mean, obs_rms_var
        self.clip_obs, self.epsilon = clip_obs, epsilon
        self.env_kwargs = dict(env_kwargs)
        # What load() read: the model file and its normalisation statistics (None if none).
        self.files: tuple[Path | None, Path | None] = (None, None)
        # A recurrent policy's state after the last call, for a caller that passes none
        # (run_episodes, evaluate): its batch size, and the state SB3's predict returned.
        self._kept_state: tuple[int, Any] = (0, None)
        kwargs = copy.deepcopy(self.env_kwargs)
        track = str(kwargs.get("track", ""))
        if is_profile(track) and not Path(track).is_file():
            # The profile it trained on has moved: the policy still runs on other tracks
            # (what evaluate.py does); only a resumed training needs that file.
            del kwargs["track"]
        self.config = EnvConfig.from_kwargs(**kwargs)

    @classmethod
    def load(
        cls, path: str | Path, env: Any = None, best: bool = True, device: str = "cpu"
    ) -> PPOAgent:
        """Load a run folder, or a ``.zip`` in it or in its ``checkpoints/``, for inference,
        with the normalisation statistics saved with that model (:func:`stats_path`;
        which files were read: :attr:`files`).

        ``best``: prefer ``best_model.zip`` over the final ``model.zip``. If ``env`` is
        given, it must be the env the policy was trained for: a different placement,
        actuator or observation raises ValueError saying which.
        """
        run_dir, model_path, config = run_files(path, best)
        zoo: ZooRun | None = config.get("zoo")
        algorithm = zoo.algorithm if zoo else None
        normalization = _observation_stats(None)
        stats: Path | None = None
        with folder_locked(model_path.parent):  # a training renews the pair at once
            model = load_ppo(model_path, algorithm, device=device)
            if config.get("hyperparams", {}).get("normalize"):
                asked = Path(path)
                if zoo is not None:
                    model, model_path, stats = _zoo_stats(model, model_path, asked, zoo, device)
                else:
                    stats = stats_path(model_path)
                    if not stats.is_file():
                        model, model_path, stats = _legacy_best(model, model_path, asked, device)
                normalization = _observation_stats(
                    _read_normalizer(stats, model_path, model.observation_space.shape)
                )
        try:
            agent = cls(model, *normalization, config["env"])
        except (TypeError, ValueError) as exc:  # an edited or foreign config.yaml
            config_file = zoo.params / "args.yml" if zoo else run_dir / "config.yaml"
            raise ValueError(f"{config_file}: its env arguments: {exc}") from None
        agent.files = (model_path, stats)
        expected = model.observation_space.shape
        layout = BogieBatch(agent.config, 1).observation_layout
        if (len(layout.names),) != expected:
            raise ValueError(
                f"{model_path}: the policy takes observations of shape {expected}, but its "
                f"config's env gives {len(layout.names)} entries"
            )
        if env is not None:
            agent.check_env(env)
        return agent

    @classmethod
    def from_model(
        cls, model: Any, env_kwargs: Mapping[str, Any], normalization: str | Path | Any = None
    ) -> PPOAgent:
        """A policy trained by your own code: an SB3 model (PPO, SAC, TD3, ...), with the
        ``VecNormalize`` it was trained under, if any (the object, or the file of its
        ``save``), behind the same ``predict`` and env checks as a ``train.py`` run.

        Without the normalisation such a policy would act on raw observations it never
        saw in training: evaluated, it would ride far worse than it learned to, with no
        error. ``env_kwargs`` are the QuarterBogie-v0 arguments it was trained with.

        Raises
        ------
        ValueError
            If the model's observation or action space is not the env's, or the
            statistics are not a VecNormalize's of observations of the model's size.

        Examples
        --------
        >>> from stable_baselines3 import PPO
        >>> from stable_baselines3.common.vec_env import VecNormalize
        >>> from agents.ppo import PPOAgent
        >>> from rail_env.envs import QuarterBogieSB3VecEnv
        >>> kw = {"placement": "secondary", "track": "random"}
        >>> venv = VecNormalize(QuarterBogieSB3VecEnv(4, **kw))
        >>> model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, device="cpu")
        >>> # ... model.learn(...); model.save("mine.zip"); venv.save("mine-stats.pkl")
        >>> agent = PPOAgent.from_model(model, kw, venv)  # or PPO.load(...), "mine-stats.pkl"
        >>> import gymnasium as gym
        >>> obs, _ = gym.make("QuarterBogie-v0", **kw).reset(seed=0)  # raw, as the env gives
        >>> action, _ = agent.predict(obs)  # normalised as in training, then the policy
        >>> action.shape, action.dtype
        ((1,), dtype('float32'))
        """
        what = type(model).__name__
        shape = getattr(getattr(model, "observation_space", None), "shape", None)
        if shape is None or not hasattr(model, "predict"):
            raise TypeError(f"not an SB3 model: a {what}, with no observation_space and predict")
        normalizer = None
        if normalization is not None:
            normalizer = _read_normalizer(normalization, f"{what} model", tuple(shape))
        agent = cls(model, *_observation_stats(normalizer), dict(env_kwargs))
        sim = BogieBatch(agent.config, 1)
        from agents.rollout import check_spaces

        check_spaces(model, sim)
        if isinstance(normalization, str | Path):
            agent.files = (None, Path(normalization))
        return agent

    def check_env(self, env: Any) -> None:
        """Raise ValueError if ``env`` is not the kind of env this policy was trained on."""
        from agents.base import design_mismatch, env_description

        config, layout = env_description(env)
        differ = design_mismatch(self.config, config)
        if differ:
            raise ValueError(f"this {self.kind} policy was trained for {differ}")
        mine, theirs = self.config.preview_offsets, config.preview_offsets
        if mine.shape != theirs.shape or not np.allclose(mine, theirs):
            raise ValueError(
                f"this {self.kind} policy was trained with {mine.size} preview points, the env has "
                f"{theirs.size}"
            )
        if len(layout.names) != self.model.observation_space.shape[0]:
            raise ValueError(
                f"observation size mismatch: policy {self.model.observation_space.shape[0]}, "
                f"env {len(layout.names)}"
            )

    def normalize(self, obs: NDArray) -> NDArray[np.float32]:
        if self.mean is None or self.var is None:
            return np.asarray(obs, dtype=np.float32)
        z = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: NDArray | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """The policy's action(s) in [-1, 1] for one observation or a batch, normalised
        as in training. A recurrent policy's ``state`` (RecurrentPPO's LSTM), if the
        caller passes none, is the one its last call returned for a batch of this size,
        as :func:`~agents.rollout.run_episodes` passes none; ``episode_start`` resets it
        where true, as SB3's ``predict`` does."""
        from agents.base import observation_batch

        c = self.config
        batch, single = observation_batch(
            observation,
            self.model.observation_space.shape[0],
            f"this {self.kind} policy ({c.placement}/{c.actuator}/{c.observation})",
        )
        if state is None and self._kept_state[0] == batch.shape[0]:
            state = self._kept_state[1]  # a recurrent policy's (RecurrentPPO's LSTM) memory
        action, state = self.model.predict(
            self.normalize(batch[0] if single else batch), state, episode_start, deterministic
        )
        self._kept_state = (batch.shape[0], state)
        return np.clip(action, -1.0, 1.0).astype(np.float32), state
