"""Runs trained by the RL Baselines3 Zoo, read for evaluation as ``train.py``'s runs are.

``python -m rl_zoo3.train --algo ppo --env QuarterBogie-v0 --gym-packages rail_env
--env-kwargs "placement:'both'"`` writes a log folder ``logs/ppo/QuarterBogie-v0_1/``
holding the final model ``QuarterBogie-v0.zip``, ``best_model.zip`` (with evaluation
on), checkpoints ``rl_model_<N>_steps.zip`` and a folder ``QuarterBogie-v0/`` with
``args.yml`` (the command's arguments, the env's among them), ``config.yml`` (the
hyperparameters) and ``vecnormalize.pkl`` (with ``normalize`` on). :func:`zoo_run`
reads such a folder: the env it trained on, its algorithm and the files to load.

The Zoo keeps one ``vecnormalize.pkl``: it saves it with each new best model and at the
end, so it is the final model's. A best model or checkpoint saved before the end has no
statistics of its own (:meth:`ZooRun.stats_of`).
"""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path
from typing import Any

import yaml

from agents.yaml_files import UniqueKeyLoader
from rail_env.envs.core import EnvConfig
from rail_env.scenarios import is_profile

ENV_IDS = ("QuarterBogie-v0", "rail_env:QuarterBogie-v0")
# The Zoo's algorithm names (rl_zoo3.utils.ALGOS) of continuous actions, and their classes.
SB3_ALGOS = {"a2c": "A2C", "ddpg": "DDPG", "ppo": "PPO", "sac": "SAC", "td3": "TD3"}
CONTRIB_ALGOS = {
    "ars": "ARS",
    "crossq": "CrossQ",
    "ppo_lstm": "RecurrentPPO",
    "tqc": "TQC",
    "trpo": "TRPO",
}
# Hyperparameters by which the Zoo wraps the env: the policy then sees what the bare env
# does not give (stacked frames, a wrapper's observation), and cannot be run on it.
WRAPPING_KEYS = ("env_wrapper", "vec_env_wrapper", "frame_stack")
_ORDERED_DICT_TAG = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


class _ZooLoader(UniqueKeyLoader):
    """YAML's safe reader, a key given twice refused, plus the one Python tag the Zoo
    writes (``args.yml`` and ``config.yml`` are dumps of an OrderedDict); any other
    Python tag is refused."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    # !!python/object/apply:collections.OrderedDict [[[key, value], ...]]
    arguments = loader.construct_sequence(node, deep=True)  # type: ignore[arg-type]
    if len(arguments) != 1 or not all(
        isinstance(pair, list) and len(pair) == 2 for pair in arguments[0]
    ):
        raise yaml.constructor.ConstructorError(
            None, None, "an OrderedDict not of [key, value] pairs", node.start_mark
        )
    pairs: dict[Any, Any] = {}
    for key, value in arguments[0]:
        if not isinstance(key, str):  # the Zoo's keys are argument and hyperparameter names
            raise yaml.constructor.ConstructorError(
                None, None, f"an OrderedDict key {key!r} that is not a name", node.start_mark
            )
        if key in pairs:  # a pair added by hand beside the Zoo's: the later one won, unsaid
            raise yaml.constructor.ConstructorError(
                None, None, f"the OrderedDict gives the key {key!r} twice", node.start_mark
            )
        pairs[key] = value
    return pairs


_ZooLoader.add_constructor(_ORDERED_DICT_TAG, _ordered_dict)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_ZooLoader)
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise ValueError(
            f"{path} is not a YAML file the RL Zoo writes (read safely: of Python's tags, "
            f"only the Zoo's OrderedDict): {exc}"
        ) from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not the RL Zoo's mapping, got {type(data).__name__}")
    return data


def literal_dict(value: str, where: str) -> dict[str, Any]:
    """The dict that the Zoo's string ``value``, ``"{'a': 1}"`` or ``"dict(a=1)"``, makes
    when the Zoo evaluates it, read here without running it; ValueError naming ``where``
    if it holds more than a dict of literals (a class, a call, a name).

    Examples
    --------
    >>> from agents.zoo import literal_dict
    >>> literal_dict("dict(net_arch=[64, 64], log_std_init=-1.0)", "policy_kwargs")
    {'net_arch': [64, 64], 'log_std_init': -1.0}
    """
    try:
        tree = ast.parse(value.strip(), mode="eval").body
    except SyntaxError as exc:
        raise ValueError(f"{where} {value!r} is not Python ({exc.msg})") from None
    try:
        kwargs = _literal(tree)
    except (ValueError, TypeError, SyntaxError, RecursionError):
        named = next(
            (
                n
                for n in ast.walk(tree)
                if isinstance(n, ast.Attribute) or (isinstance(n, ast.Name) and n.id != "dict")
            ),
            None,
        )
        what = f"it names {ast.unparse(named)!r}, " if named is not None else ""
        raise ValueError(
            f"{where} {value!r} is not a dict of literals: {what}which a file cannot give "
            "(numbers, text, true/false, lists and dicts, dict(name=value, ...) too, can)"
        ) from None
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise ValueError(f"{where} {value!r} is not a dict of names and values")
    return kwargs


def _literal(node: ast.AST) -> Any:
    """The value of a literal's syntax tree, ``dict(name=value, ...)`` calls among it
    (the Zoo writes ``dict(net_arch=dict(pi=[64], vf=[64]))``), and torch.nn's classes
    (``nn.ReLU``) as their names; ValueError for others."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if node.args or any(k.arg is None for k in node.keywords):  # dict(x), dict(**x)
            raise ValueError("only dict(name=value, ...) is read")
        return {str(k.arg): _literal(k.value) for k in node.keywords}
    if isinstance(node, ast.List | ast.Tuple):
        items = [_literal(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):  # {**x}
            raise ValueError("only literal keys are read")
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values, strict=True)}  # type: ignore[arg-type]
    if isinstance(node, ast.Attribute) and ast.unparse(node.value) in ("nn", "th.nn", "torch.nn"):
        return node.attr  # nn.ReLU: a class the hyperparameters name (activation_fn: ReLU)
    return ast.literal_eval(node)


def normalize_kwargs(value: Any, where: str) -> dict[str, Any] | None:
    """VecNormalize's arguments from the Zoo's ``normalize`` hyperparameter, or None if
    off: ``true``, or a string the Zoo evaluates, ``"{'norm_obs': True, 'norm_reward':
    False}"`` or ``"dict(norm_obs=True)"``, read here without running it.

    Examples
    --------
    >>> from agents.zoo import normalize_kwargs
    >>> normalize_kwargs(True, "config.yml"), normalize_kwargs(False, "config.yml")
    ({}, None)
    >>> normalize_kwargs("dict(norm_obs=False, norm_reward=True)", "config.yml")
    {'norm_obs': False, 'norm_reward': True}
    """
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, str):
        return literal_dict(value, f"{where}: normalize")
    raise ValueError(
        f"{where}: normalize must be true, false or a dict of VecNormalize's arguments, "
        f"got {value!r}"
    )


def zoo_section(table: dict[Any, Any], where: str) -> dict[str, Any] | None:
    """A hyperparameter file in the Zoo's format (sections named by env ids, its
    ``hyperparams/ppo.yml``) as one of train.py's: QuarterBogie-v0's section, its strings
    read as the Zoo reads them (``normalize``, ``policy_kwargs``), under ``default``;
    the other envs' sections left aside. None if ``table`` has no section of the env.
    ValueError for the Zoo's keys that wrap the env, which train.py does not."""
    ours = [key for key in table if key in ENV_IDS]
    if not ours:
        return None
    section = dict(table[ours[-1]] or {})
    wrapping = [k for k in (*WRAPPING_KEYS, "callback") if section.get(k)]
    if wrapping:
        raise ValueError(
            f"hyperparameter file {where}: {', '.join(wrapping)} (the RL Zoo's) cannot be "
            "given to train.py, which trains the bare env with its own callbacks"
        )
    for key in ("normalize", "policy_kwargs"):
        if isinstance(section.get(key), str):
            section[key] = literal_dict(section[key], f"hyperparameter file {where}: {key}")
    return {"default": section}


@dataclasses.dataclass(frozen=True)
class ZooRun:
    """An RL Zoo log folder trained on QuarterBogie-v0 (read by :func:`zoo_run`).

    Attributes
    ----------
    folder : Path
        The log folder, ``logs/<algo>/QuarterBogie-v0_<N>``.
    params : Path
        Its folder of ``args.yml``, ``config.yml`` and ``vecnormalize.pkl``.
    algo : str
        The Zoo's name of the algorithm (``ppo``, ``sac``, ...).
    algorithm : type
        Its SB3 (or SB3-Contrib) class, whose ``load`` reads the run's models.
    env_kwargs : dict
        The env's arguments (``--env-kwargs``), with its placement and actuator.
    normalize : bool
        Whether it trained under VecNormalize.
    timesteps : int or None
        Its budget (``-n``, else ``n_timesteps`` in the hyperparameters).
    """

    folder: Path
    params: Path
    algo: str
    algorithm: type
    env_kwargs: dict[str, Any]
    normalize: bool
    timesteps: int | None

    @property
    def final_model(self) -> Path:
        """The model the Zoo saves when training ends (or on Ctrl-C)."""
        return self.folder / f"{self.params.name}.zip"

    @property
    def stats(self) -> Path:
        """The one ``vecnormalize.pkl`` the Zoo keeps: the final model's."""
        return self.params / "vecnormalize.pkl"

    def model_file(self, asked: Path, best: bool) -> Path:
        """The model ``asked`` names: a ``.zip`` itself; the folder's ``best_model.zip``
        if ``best`` and the folder has one, else its final model. ValueError if missing."""
        if asked.suffix == ".zip":
            if not asked.is_file():
                raise ValueError(f"model file {asked} does not exist")
            return asked
        best_model = self.folder / "best_model.zip"
        if best and best_model.is_file():
            return best_model
        if self.final_model.is_file():
            return self.final_model
        other = (
            "let the training finish (the final model's are the only statistics it keeps)"
            if self.normalize
            else "name a checkpoint (rl_model_<N>_steps.zip) in it, or let the training finish"
        )
        raise ValueError(
            f"{self.folder} has no {self.final_model.name}, the model the RL Zoo saves when "
            f"training ends (or on Ctrl-C): {other}"
        )

    def stats_of(self, model_path: Path) -> Path | None:
        """The statistics of ``model_path``: SB3's checkpoint statistics beside a
        checkpoint that has them (``rl_model_vecnormalize_<N>_steps.pkl``), the one
        ``vecnormalize.pkl`` for the final model, else None (they were overwritten)."""
        checkpoint = re.fullmatch(r"(.+)_(\d+)_steps", model_path.stem)
        if checkpoint:
            own = model_path.with_name(f"{checkpoint[1]}_vecnormalize_{checkpoint[2]}_steps.pkl")
            if own.is_file():
                return own
        if model_path.resolve() == self.final_model.resolve():
            return self.stats
        return None

    def config(self) -> dict[str, Any]:
        """The run as a ``train.py`` config: what :class:`~agents.ppo.PPOAgent` and
        evaluate.py read of a run; ``zoo`` holds this run, for what only the Zoo's has."""
        return {
            "env": dict(self.env_kwargs),
            "hyperparams": {"normalize": self.normalize},
            "timesteps": self.timesteps,
            "zoo": self,
        }


def _params_folder(path: Path) -> Path | None:
    """The Zoo params folder (holding ``args.yml``) that ``path`` is, or is in, or the one
    sub-folder of the log folder ``path``; None if it is none of these."""
    if path.suffix == ".zip":
        path = path.parent
    if (path / "args.yml").is_file():
        return path
    if not path.is_dir():
        return None
    found = [p.parent for p in path.glob("*/args.yml")]
    return found[0] if len(found) == 1 else None  # the Zoo's rule (get_trained_models)


def is_zoo_run(path: str | Path) -> bool:
    """Whether ``path`` is an RL Zoo log folder, its params folder or a ``.zip`` in it."""
    return _params_folder(Path(path)) is not None


def algorithm_class(algo: str, where: str) -> type:
    """The SB3 (or SB3-Contrib) class of the Zoo's algorithm name ``algo``."""
    import importlib

    if algo in SB3_ALGOS:
        return getattr(importlib.import_module("stable_baselines3"), SB3_ALGOS[algo])
    if algo in CONTRIB_ALGOS:
        try:
            contrib = importlib.import_module("sb3_contrib")
        except ImportError:
            raise ValueError(
                f"{where}: trained with {CONTRIB_ALGOS[algo]} ({algo}), which is in "
                "SB3-Contrib: pip install sb3-contrib"
            ) from None
        return getattr(contrib, CONTRIB_ALGOS[algo])
    known = ", ".join(sorted({*SB3_ALGOS, *CONTRIB_ALGOS}))
    raise ValueError(
        f"{where}: algorithm {algo!r} cannot act in QuarterBogie-v0 (its actions are "
        f"continuous); the Zoo's that can: {known}"
    )


def zoo_run(path: str | Path) -> ZooRun:
    """The RL Zoo run that ``path`` names: its log folder, its params folder
    (``QuarterBogie-v0/``) or a ``.zip`` in the log folder.

    Raises
    ------
    ValueError
        If ``path`` is not in a Zoo log folder; if the run trained on another env, with a
        wrapper or stacked frames (the policy sees what the bare env does not give), or
        with an algorithm of discrete actions; or if its files are not the Zoo's.
    """
    path = Path(path)
    params = _params_folder(path)
    if params is None:
        raise ValueError(f"{path} is not an RL Zoo log folder (one with <env>/args.yml)")
    args = _read_yaml(params / "args.yml")
    where = str(params / "args.yml")
    env_id = args.get("env")
    if env_id not in ENV_IDS:
        raise ValueError(f"{where}: the run trained on env {env_id!r}, not QuarterBogie-v0")
    hyperparams = _read_yaml(params / "config.yml") if (params / "config.yml").is_file() else {}
    wrapped = [k for k in WRAPPING_KEYS if hyperparams.get(k)]
    if wrapped:
        raise ValueError(
            f"{params / 'config.yml'}: the run wrapped the env ({', '.join(wrapped)}), so its "
            "policy takes observations the bare QuarterBogie-v0 does not give; evaluate.py "
            "runs the env unwrapped"
        )
    algo = str(args.get("algo"))
    algorithm = algorithm_class(algo, where)  # a clear error now, not at loading
    env_kwargs = args.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{where}: env_kwargs is not a mapping ({env_kwargs!r})")
    defaults = {f.name: f.default for f in dataclasses.fields(EnvConfig)}
    # what a run's description and the checks of a mismatched env name
    identity = {k: defaults[k] for k in ("placement", "actuator", "observation")}
    env_kwargs = {**identity, **env_kwargs}
    track = env_kwargs.get("track")
    if isinstance(track, str) and is_profile(track) and not Path(track).is_absolute():
        env_kwargs["track"] = str(_zoo_working_folder(params.parent, args) / track)
    norm = normalize_kwargs(hyperparams.get("normalize"), str(params / "config.yml"))
    budget = _count(args.get("n_timesteps"))  # -1 unless given: the hyperparameters' own
    return ZooRun(
        folder=params.parent,
        params=params,
        algo=algo,
        algorithm=algorithm,
        env_kwargs=env_kwargs,
        normalize=norm is not None,
        timesteps=budget or _count(hyperparams.get("n_timesteps")),
    )


def _zoo_working_folder(run: Path, args: dict[str, Any]) -> Path:
    """The folder the Zoo was run in, whose paths a run's relative ``--env-kwargs`` track
    is relative to: ``run`` is ``<log_folder>/<algo>/<env>_<n>`` in it. Where the run
    is no longer under its ``log_folder`` (moved, or the log folder absolute), the run's
    own folder, the nearest guess (evaluate.py's note of a profile trained on then
    compares the file that guess names)."""
    logs = Path(str(args.get("log_folder") or "logs"))
    under = run.resolve().parent.parent  # <log_folder>
    if not logs.is_absolute() and under.parts[-len(logs.parts) :] == logs.parts:
        return under.parents[len(logs.parts) - 1]
    return run.resolve()


def _count(value: Any) -> int | None:
    """A positive step count as the Zoo reads one (``int(float(...))``: YAML reads ``1e6``
    as text), or None."""
    if isinstance(value, bool):
        return None
    try:
        count = int(float(value))
    except (TypeError, ValueError, OverflowError):
        return None
    return count if count > 0 else None
