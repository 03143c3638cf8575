"""Tune the gains of a classical controller on the env's own return, with Optuna.

    python -m agents.tune --controller pid --placement secondary [--actuator ideal]
        [--trials N] [--episodes 8] [--track KIND|FILE.csv] [--profile-start M|random]
        [--spectrum NAME] [--speed M_PER_S] [--weighting Wk|Wb|Sperling] [--config FILE]
        [--storage URL] [--study NAME] [--polish N] [--write-gains] [--gains-dir DIR]

The objective is the mean episode return over *training* track seeds, the same for
every trial, so trials compare fairly; held-out evaluation seeds are never used. The env
is the one PPO trains on for the case (``env`` in ``agents/hyperparams/ppo.yml``: its
tracks, ``random`` by default, and reward weights), so a baseline and PPO are fitted to
the same tracks and the same cost. On a profile CSV (``--track``) the episodes start
at random along it, as train.py's do. The default storage is a SQLite file under
``runs/tune/``; any Optuna storage URL works, and several processes (or machines) given
the same ``--storage`` and ``--study`` join one study and stop when it has ``--trials``
trials finished or under way in total (not counting failed ones: the same command run
after a Ctrl-C makes up the trial it failed). Each case runs one study per sampler
(TPE, multivariate TPE), each starting from the gains already there for the case
(shipped, and in ``--gains-dir``), so that a search never ends worse than the gains it
would replace; then Nelder-Mead (SciPy) polishes the best trial in the logarithm of the
gains (``--polish`` evaluations, added to its study; each worker of a shared study
polishes at its end). ``--write-gains`` stores the best gains, the objective, the env and the
command that made them in ``agents/gains/``, where the controllers load them by default
(or in ``--gains-dir DIR``, for an env of your own: ``evaluate.py --gains-dir DIR``
compares against them). Gains used on an env with another bogie, cost, control period or
force limit than they were tuned on warn that the comparison is not on equal terms. A
study of the same name continues where it stopped: delete its database (or name another
``--study``) to start afresh.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import json
import os
import shlex
import socket
import sys
import time
import warnings
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from numpy.typing import NDArray

from agents.base import (
    TUNABLE,
    gains_file,
    load_gains,
    loops,
    observation_for,
    tuning_differences,
)
from agents.cli import (
    HelpFormatter,
    add_profile_start_flag,
    add_weighting_flag,
    check_env_of,
    disk_failures_exit,
    interrupt_exits,
    line_flags_unused,
    set_profile_start,
    writable_or_exit,
)
from agents.pid import GAIN_NAMES
from agents.ppo import load_hyperparams
from agents.rollout import run_episodes
from rail_env.actuators import ACTUATORS
from rail_env.files import run_command, write_text_atomic
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES, TRACK_KINDS, is_profile, train_seeds
from rail_env.tracks import SPECTRA
from rail_env.user_warnings import warn_user, warnings_said_once

GAINS_DIR = Path(__file__).resolve().parent / "gains"
# Tuning seeds: a fixed block of training seeds, away from those PPO starts with.
TUNING_SEED_OFFSET = 500_000

# Search ranges (log-uniform), SI units.
PID_RANGES = {"kp": (1.0, 1e5), "ki": (1e2, 2e6), "kd": (0.1, 1e4)}
SKYHOOK_RANGE = (1e3, 2e6)  # N s/m
# Hydraulic inner force loop; one gain per cylinder on `both`. From 0.01: the primary
# cylinders' tuned gains sat at a lower bound of 0.3 (0.32-0.36), 2026-12-18.
FORCE_LOOP_RANGE = (0.01, 30.0)
# The PID's output low-pass on the ideal actuator, s (the lag and hydraulic actuators are
# such filters themselves). From 1 ms, a tenth of the control step: no filter at all.
OUTPUT_FILTER_RANGE = (1e-3, 0.1)
# Multiplier of R. Below 1 the Riccati pencil is ill-posed in most cases (those trials are
# pruned), not for the primary hydraulic servo: its optimum lies near 0.07, where the
# range stopping at 1 left LQR's return at -252.1 against -219.8 (2026-12-23).
LQR_RANGE = (0.01, 30.0)
# One study per sampler, the best of them kept: the objective has separate optima (the
# secondary PID: returns -193 and -262 on random tracks; the primary hydraulic one: -248
# and -574), and each sampler alone locked onto a worse one in some of the 27 cases.
SAMPLERS = ("tpe", "mvtpe")
# A running trial's heartbeat (s), and the silence after which it is taken for dead: long
# enough for a worker busy in a trial's training, or waiting on a shared SQLite file.
HEARTBEAT_SECONDS = 60
GRACE_SECONDS = 300
# Nelder-Mead evaluations after the search. TPE can miss a narrow optimum by far: for
# a 24 kN secondary actuator its 400 trials returned -199.3, the 12 kN gains -129.4 and
# 200 evaluations of Nelder-Mead from them -105.5 (2026-12-23).
POLISH_EVALUATIONS = 150
POLISH_STEP = 0.5  # the first simplex's edge in the log of each gain: a factor of 1.65


def env_kwargs(
    controller: str,
    placement: str,
    actuator: str,
    seconds: float,
    track: str | None = None,
    config: Path | None = None,
) -> dict[str, Any]:
    """The env a baseline is tuned on: the one PPO trains on for the case (``env`` in
    ``agents/hyperparams/ppo.yml`` or ``config``: tracks, reward weights), with the
    controller's own observation and ``track`` if given."""
    env = dict(load_hyperparams(placement, actuator, config).get("env", {}))
    env.update(
        placement=placement,
        actuator=actuator,
        episode_seconds=seconds,
        observation=observation_for(controller),
    )
    if track is not None:
        env["track"] = track
    env.setdefault("track", "mixed")
    return env


def suggest(
    trial: optuna.Trial, controller: str, placement: str, actuator: str = "ideal"
) -> dict[str, Any]:
    """The controller's keyword arguments for one trial."""
    if controller == "lqr":
        return {"weight_scale": trial.suggest_float("weight_scale", *LQR_RANGE, log=True)}
    gains: dict[str, Any] = {}
    for loop in loops(placement):
        if controller == "pid":
            gains[loop] = {
                g: trial.suggest_float(f"{loop}_{g}", *PID_RANGES[g], log=True) for g in GAIN_NAMES
            }
        else:
            gains[loop] = trial.suggest_float(f"{loop}_c_sky", *SKYHOOK_RANGE, log=True)
    if controller == "pid" and actuator == "ideal":
        gains["output_filter"] = trial.suggest_float(
            "output_filter", *OUTPUT_FILTER_RANGE, log=True
        )
    kw: dict[str, Any] = {"gains": gains}
    if actuator == "hydraulic":
        if placement == "both":  # two cylinders, each its own loop
            kw["force_loop_gain"] = {
                loop: trial.suggest_float(f"{loop}_force_loop_gain", *FORCE_LOOP_RANGE, log=True)
                for loop in loops(placement)
            }
        else:
            kw["force_loop_gain"] = trial.suggest_float(
                "force_loop_gain", *FORCE_LOOP_RANGE, log=True
            )
    return kw


def kwargs_from_params(controller: str, placement: str, params: dict[str, float]) -> dict[str, Any]:
    """Invert :func:`suggest` for a finished trial's ``params``."""
    if controller == "pid":
        gains: dict[str, Any] = {
            loop: {g: params[f"{loop}_{g}"] for g in GAIN_NAMES} for loop in loops(placement)
        }
    elif controller == "skyhook":
        gains = {loop: params[f"{loop}_c_sky"] for loop in loops(placement)}
    else:
        return {"weight_scale": params["weight_scale"]}
    if "output_filter" in params:
        gains["output_filter"] = params["output_filter"]
    if "force_loop_gain" in params:
        gains["force_loop_gain"] = params["force_loop_gain"]
    elif f"{loops(placement)[0]}_force_loop_gain" in params:
        gains["force_loop_gain"] = {
            loop: params[f"{loop}_force_loop_gain"] for loop in loops(placement)
        }
    return {"gains": gains}


def params_from_gains(controller: str, placement: str, gains: Any) -> dict[str, float]:
    """The trial parameters of a gains file's ``gains``: :func:`kwargs_from_params`
    inverted. KeyError or TypeError if they are not this case's."""
    if controller == "lqr":
        return {"weight_scale": float(gains["weight_scale"])}
    params: dict[str, float] = {}
    for loop in loops(placement):
        if controller == "pid":
            params.update({f"{loop}_{g}": float(gains[loop][g]) for g in GAIN_NAMES})
        else:
            params[f"{loop}_c_sky"] = float(gains[loop])
    if "output_filter" in gains:
        params["output_filter"] = float(gains["output_filter"])
    loop_gain = gains.get("force_loop_gain")
    if isinstance(loop_gain, dict):
        params.update(
            {f"{loop}_force_loop_gain": float(loop_gain[loop]) for loop in loops(placement)}
        )
    elif loop_gain is not None:
        params["force_loop_gain"] = float(loop_gain)
    return params


def search_space(
    controller: str, placement: str, actuator: str
) -> dict[str, optuna.distributions.BaseDistribution]:
    """The distributions :func:`suggest` draws the case's parameters from."""
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # not "A new study created"
    try:
        probe = optuna.create_study().ask()
    finally:
        optuna.logging.set_verbosity(verbosity)
    suggest(probe, controller, placement, actuator)
    return dict(probe.distributions)


def in_space(params: dict[str, float], space: dict[str, Any]) -> bool:
    """Whether ``params`` name exactly the space's parameters, each within its range."""
    return set(params) == set(space) and all(
        space[k].low <= v <= space[k].high for k, v in params.items()
    )


def starting_points(
    controller: str,
    placement: str,
    actuator: str,
    folders: list[Path],
    space: dict[str, Any] | None = None,
) -> list[tuple[Path, dict[str, float]]]:
    """The gains of the case in ``folders`` (the shipped ones, a ``--gains-dir``) that are
    points of its search space (``space``, if the caller has it already), with their
    files."""
    if space is None:
        space = search_space(controller, placement, actuator)
    points: list[tuple[Path, dict[str, float]]] = []
    for folder in dict.fromkeys(f.resolve() for f in folders):
        try:
            record = load_gains(controller, placement, actuator, folder)
        except ValueError as exc:  # damaged (load_gains names the file)
            warn_user(f"the search does not start from these gains: {exc}")
            continue
        if record is None:
            continue
        try:
            params = params_from_gains(controller, placement, record["gains"])
        except (KeyError, TypeError, ValueError) as exc:  # another case's layout, or text
            what = f"no entry {exc}" if isinstance(exc, KeyError) else str(exc)
            warn_user(
                f"the search does not start from the gains of {record['path']}: they are "
                f"not {controller} gains of placement {placement!r} ({what})"
            )
            continue
        if not in_space(params, space):  # a search need not then end at least as good
            where = (
                f"they lie outside its ranges ({describe_space(space)})"
                if set(params) == set(space)
                else f"they set {sorted(params)}, and it searches {sorted(space)}"
            )
            warn_user(f"the search does not start from the gains of {record['path']}: {where}")
        elif all(params != p for _, p in points):
            points.append((Path(record["path"]), params))
    return points


def describe_space(space: dict[str, Any]) -> str:
    """The search's parameters and their ranges, for a message."""
    return ", ".join(f"{k} in [{v.low:g}, {v.high:g}]" for k, v in sorted(space.items()))


def gains_label(path: Path) -> str:
    """How a result file names the gains it started from: the shipped ones by their place
    in the package (``agents/gains/...``, the same on every machine), others by path."""
    if path.resolve().parent == GAINS_DIR:
        return f"agents/gains/{path.name}"
    return str(path)


def polish(
    study: optuna.Study,
    evaluate: Any,
    space: dict[str, Any],
    evaluations: int,
    progress: bool = False,
) -> tuple[float, float]:
    """Nelder-Mead from ``study``'s best trial, in the logarithm of its parameters and
    within their ranges; each evaluation ``evaluate(params)`` (the mean return, None if
    the gains cannot be built) is added to the study. Returns the best value before and
    after; ``progress`` shows a bar of the evaluations."""
    from scipy.optimize import minimize  # 0.3 s to import: not for --help
    from tqdm import tqdm

    names = sorted(space)
    before = float(study.best_value)
    start = np.log([study.best_trial.params[k] for k in names])
    lowest = np.array([space[k].low for k in names])
    highest = np.array([space[k].high for k in names])
    low, high = np.log(lowest), np.log(highest)
    simplex = [start]
    for i in range(len(names)):  # an edge per gain, turned back inside at a bound
        vertex = start.copy()
        vertex[i] += POLISH_STEP if start[i] + POLISH_STEP <= high[i] else -POLISH_STEP
        simplex.append(vertex)

    bar = tqdm(total=evaluations, unit="evaluation", desc="polish", disable=not progress)

    def cost(x: NDArray[np.float64]) -> float:
        # clipped after exp too: exp(log(0.1)) is 0.10000000000000002, outside the range
        values = np.clip(np.exp(x), lowest, highest)
        params = {k: float(v) for k, v in zip(names, values, strict=True)}
        value = evaluate(params)
        bar.update()
        if value is None:
            return float("inf")
        study.add_trial(
            optuna.trial.create_trial(
                params=params,
                distributions={k: space[k] for k in names},
                value=value,
                user_attrs={"polish": True},
            )
        )
        return -value

    with bar:
        minimize(
            cost,
            start,
            method="Nelder-Mead",
            bounds=list(zip(low, high, strict=True)),
            options={"maxfev": evaluations, "initial_simplex": np.array(simplex), "xatol": 1e-3},
        )
    return before, float(study.best_value)


def build(controller: str, kw: dict[str, Any], env_kw: dict[str, Any]) -> Any:
    from agents.lqr import LQRController
    from agents.pid import PIDController
    from agents.skyhook import SkyhookController
    from rail_env.envs.core import BogieBatch, EnvConfig

    config = EnvConfig.from_kwargs(**env_kw)
    layout = BogieBatch(config, 1).observation_layout
    cls = {"pid": PIDController, "skyhook": SkyhookController, "lqr": LQRController}[controller]
    return cls(config, layout, **kw)


def make_sampler(name: str, trials: int) -> optuna.samplers.BaseSampler:
    """One of :data:`SAMPLERS`: TPE over each gain on its own after 10 random trials, or
    multivariate TPE (the gains interact) after a quarter of the trials at random."""
    if name == "tpe":
        return optuna.samplers.TPESampler(n_startup_trials=10, seed=None)
    return optuna.samplers.TPESampler(
        n_startup_trials=max(10, trials // 4), multivariate=True, seed=None
    )


def retry_once() -> optuna.storages.RetryHeartbeatStaleTrialCallback:
    """Optuna's callback that queues a dead trial's parameters again, once (a trial that
    kills its process each time is not tried for ever), without its "experimental"
    warning on every run."""
    with warnings.catch_warnings():  # "experimental" since Optuna 2.8, warned at __init__
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)


def open_study(
    storage: str,
    study: str,
    sampler: optuna.samplers.BaseSampler,
    attempts: int = 5,
    heartbeat: bool = False,
    prog: str = "python -m agents.tune",
) -> optuna.Study:
    """Create or join the study; workers starting together may race to create the
    schema of a fresh database, so a failed attempt is retried before giving up.

    With ``heartbeat`` (tune_ppo.py's trials of minutes), running trials beat Optuna's
    heartbeat into the storage. A trial whose process died (killed, the machine
    restarted, the study's disk full) stops beating; the next trial asked of the study,
    by any worker, marks it failed, not RUNNING for ever, and queues its parameters to
    be tried once more (:data:`HEARTBEAT_SECONDS`). Not for this module's trials of
    seconds, which it slowed by a fifth (60 trials of one episode each: 22.7-24.3 s
    against 18.7-19.6 s, 2026-12-24). Both tuners also fail, at once, a trial whose
    process is gone from this machine (:func:`fail_dead_trials`).

    A storage that cannot be opened is a usage error (exit 2) from ``prog``, naming it.
    """
    for attempt in range(attempts):
        try:
            rdb: str | optuna.storages.RDBStorage = storage
            if heartbeat:
                with warnings.catch_warnings():  # "experimental" since Optuna 2.8
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    rdb = optuna.storages.RDBStorage(  # what optuna makes of a URL, and beat
                        storage,
                        heartbeat_interval=HEARTBEAT_SECONDS,
                        grace_period=GRACE_SECONDS,
                        heartbeat_stale_trial_callback=retry_once(),
                    )
            return optuna.create_study(
                storage=rdb,
                study_name=study,
                direction="maximize",
                load_if_exists=True,
                sampler=sampler,
            )
        except Exception as exc:  # SQLAlchemy, Redis, journal: errors differ by backend
            if attempt == attempts - 1:
                # a file's path for a URL: the mistake Optuna's message does not name
                hint = f"; for a file, sqlite:///{storage}" if "://" not in storage else ""
                print(
                    f"{prog}: error: cannot open Optuna storage {storage!r}: {exc}{hint}",
                    file=sys.stderr,
                )
                raise SystemExit(2) from None
            time.sleep(0.2 * (attempt + 1))
    raise AssertionError("unreachable")


TAKEN = (
    optuna.trial.TrialState.RUNNING,
    optuna.trial.TrialState.COMPLETE,
    optuna.trial.TrialState.PRUNED,
)  # a trial's place among --trials: not FAIL, nor WAITING


def trials_taken(study: optuna.Study, before: int | None = None) -> int:
    """The study's search trials done or under way (another worker's; with ``before``,
    only those begun before that trial, so two workers starting the last trial together
    do not each give way to the other): not one a Ctrl-C failed, so the same command
    makes it up, nor a polish's, so a larger --trials goes on searching, nor those that
    found the study full."""
    return sum(
        "polish" not in t.user_attrs
        and "study_full" not in t.user_attrs
        and (t.state != optuna.trial.TrialState.RUNNING or before is None or t.number < before)
        for t in study.get_trials(deepcopy=False, states=TAKEN)
    )


WORKER = "worker"  # the user attribute naming the process that runs a trial


@functools.cache
def this_machine() -> str:
    """This host and, on Linux, this boot of it and this process-id namespace (containers
    sharing the host's name have their own): where a process id names one process."""
    boot = namespace = ""
    with contextlib.suppress(OSError):
        boot = Path("/proc/sys/kernel/random/boot_id").read_text(encoding="utf-8").strip()
    with contextlib.suppress(OSError):
        namespace = os.readlink("/proc/self/ns/pid")
    return f"{socket.gethostname()}/{boot}/{namespace}"


def mark_worker(trial: optuna.Trial) -> None:
    """Record in ``trial`` the process running it, for :func:`fail_dead_trials`. The
    trial's own number goes with it: a retry, which copies the attributes of the trial
    it retries, is not taken for that trial's process before its own run marks it."""
    trial.set_user_attr(WORKER, f"{this_machine()}/{os.getpid()}#{trial.number}")


def process_gone(pid: int) -> bool:
    """Whether process ``pid`` has ended (a zombie too); False when it cannot be told."""
    if os.name != "posix":  # Windows' os.kill(pid, 0) would end the process
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's
        return False
    with contextlib.suppress(OSError, IndexError):
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8")
        return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")  # the state after the name
    return False


def fail_dead_trials(study: optuna.Study, prog: str) -> list[int]:
    """Mark failed the study's RUNNING trials whose process, on this machine, is gone
    (killed with SIGKILL or by the out-of-memory killer), and queue each one's
    parameters to be tried once more; return their numbers.

    Such a trial stayed RUNNING: it counted among ``--trials``, so the study continued
    ended a trial short, and its parameters were never tried. A trial run on another
    machine, in another container or before a restart, or not yet marked by
    :func:`mark_worker`, is left to Optuna's heartbeat (:func:`open_study`), or left as
    it is.
    """
    machine, retry = this_machine(), retry_once()
    failed = []
    running = (optuna.trial.TrialState.RUNNING,)
    for trial in study.get_trials(deepcopy=False, states=running):
        where, _, number = str(trial.user_attrs.get(WORKER, "")).rpartition("#")
        host, _, pid = where.rpartition("/")
        if host != machine or number != str(trial.number) or not pid.isdigit():
            continue
        if int(pid) == os.getpid() or not process_gone(int(pid)):
            continue
        try:
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
        except (ValueError, optuna.exceptions.UpdateFinishedTrialError):
            continue  # another worker failed it first, and queued it again
        retry(study, trial)
        failed.append(trial.number)
        print(
            f"{prog}: note: trial {trial.number} of study {study.study_name!r} was left "
            f"running by process {pid}, which is gone: marked failed, and its parameters "
            "queued to be tried again",
            file=sys.stderr,
        )
    return failed


def say_full(prog: str, study: optuna.Study, taken: int, trials: int) -> None:
    """Note on stderr that ``study`` holds its ``trials`` already, so this run adds none
    (the same command run again, say): silence read as a search that ran."""
    print(
        f"{prog}: note: study {study.study_name!r} has {taken} trial{'s' * (taken != 1)} of "
        f"the {trials} asked (--trials) already: none run; a larger --trials searches on",
        file=sys.stderr,
    )


def stop_when_full(trials: int) -> Callable[[optuna.Study, optuna.trial.FrozenTrial], None]:
    """A MaxTrialsCallback counted as :func:`trials_taken`: after its trial, a worker
    starts no more once ``trials`` are done or under way."""

    def done(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if trials_taken(study) >= trials:
            study.stop()

    return done


def optimize_shared(optimize: Callable[[], object], attempts: int = 20) -> None:
    """``optimize()`` (a ``study.optimize``), called again when it stops on a trial that
    another worker finished first.

    SQLite does not lock rows, so two workers starting together can both take one queued
    trial (the case's own settings, which each queues); the second to finish cannot
    record it, and Optuna raises out of ``optimize`` (UpdateFinishedTrialError, or
    "Cannot tell a COMPLETE trial" when the other finished before this one's tell
    began), which ended that worker. The trial's result is the first worker's; this
    worker goes on with the study. ``optimize`` must stop at the study's trials in all
    (a MaxTrialsCallback), not at a count of its own, since it is called afresh.
    """
    for attempt in range(attempts):
        try:
            optimize()
            return
        except (optuna.exceptions.UpdateFinishedTrialError, ValueError) as exc:
            taken = isinstance(exc, optuna.exceptions.UpdateFinishedTrialError) or str(
                exc
            ).startswith("Cannot tell a ")  # Optuna's words for a trial already finished
            if not taken or attempt == attempts - 1:
                raise


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m agents.tune",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--controller", required=True, choices=TUNABLE, help="controller to tune")
    parser.add_argument("--placement", required=True, choices=PLACEMENTS, help="placement")
    parser.add_argument(
        "--actuator", default="ideal", choices=ACTUATORS, help="actuator (default: ideal)"
    )
    parser.add_argument(
        "--trials",
        type=int,
        default=None,
        help="finished trials in each sampler's study (default 200; 400 for placement both, "
        "whose PID has six gains)",
    )
    parser.add_argument("--episodes", type=int, default=8, help="training tracks per trial")
    parser.add_argument(
        "--track",
        default=None,
        help=f"training tracks of the objective: one of {list(TRACK_KINDS)} or a profile CSV "
        "(default: those PPO trains on, ppo.yml)",
    )
    add_profile_start_flag(parser, "episode of the objective")
    parser.add_argument(
        "--spectrum",
        default=None,
        choices=SPECTRA,
        help="the random tracks' spectrum (as train.py --spectrum; default: ppo.yml's, fra4)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="M_PER_S",
        help="the tracks' speed, m/s (as train.py --speed; default: ppo.yml's, 30)",
    )
    add_weighting_flag(parser, " (as train.py --weighting)")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="PPO hyperparameter file whose env to tune on (overrides "
        "agents/hyperparams/ppo.yml key by key, as in train.py)",
    )
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length, s")
    parser.add_argument("--storage", default=None, help="Optuna storage URL (default: SQLite)")
    parser.add_argument("--study", default=None, help="study name (default from the case)")
    parser.add_argument(
        "--polish",
        type=int,
        default=POLISH_EVALUATIONS,
        metavar="N",
        help="Nelder-Mead evaluations from the best trial after the search (0: none)",
    )
    parser.add_argument("--write-gains", action="store_true", help="ship the best gains")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "--gains-dir",
        type=Path,
        default=GAINS_DIR,
        help="where --write-gains writes (default: agents/gains/, the shipped gains every "
        "controller loads); the case's gains there, if any, are among the search's "
        "starting points. For an env of your own (--config), give another folder and "
        "evaluate.py --gains-dir it",
    )
    args = parser.parse_args(argv)
    if args.trials is None:
        # 40 trials left the secondary PID's return 7 % short of 200 trials' (random tracks)
        args.trials = 400 if args.placement == "both" and args.controller == "pid" else 200
    if args.trials < 1 or args.episodes < 1:
        parser.error("--trials and --episodes must be >= 1")
    if args.polish < 0:
        parser.error(f"--polish must be >= 0, got {args.polish}")
    if args.episodes > MAX_EPISODES:  # one batch a trial, its whole history recorded
        parser.error(f"--episodes must be at most {MAX_EPISODES}, got {args.episodes}")
    if not args.write_gains and not args.gains_dir.is_dir():
        parser.error(
            f"--gains-dir {args.gains_dir} is not a folder (without --write-gains, it only "
            "gives the search starting gains)"
        )
    return args


@warnings_said_once("python -m agents.tune")
def main(argv: list[str] | None = None) -> dict[str, Any]:
    from rail_env.envs.core import EnvConfig

    args = parse_args(argv)
    case = f"{args.controller}-{args.placement}-{args.actuator}"

    def tuning_env(config_file: Path | None) -> dict[str, Any]:
        env_kw = env_kwargs(
            args.controller, args.placement, args.actuator, args.seconds, args.track, config_file
        )
        given = ("spectrum", "speed", "weighting")
        env_kw.update({k: getattr(args, k) for k in given if getattr(args, k) is not None})
        unused = line_flags_unused(args, str(env_kw["track"]))
        if unused:
            raise ValueError(unused)
        set_profile_start(env_kw, args.profile_start)
        return env_kw

    try:  # the config file and the env it gives, before any study exists
        env_kw = tuning_env(args.config)
        config = check_env_of(env_kw, args.config, lambda: tuning_env(None))
        if is_profile(config.track):  # found from any folder, as train.py keeps it
            env_kw["track"] = str(Path(config.track).resolve())
    except (ValueError, TypeError) as exc:
        print(f"python -m agents.tune: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.write_gains and args.gains_dir.resolve() == GAINS_DIR.resolve():
        # The shipped gains are for the case's nominal env, which every default comparison
        # runs: gains for another bogie or cost would replace them there.
        nominal = env_kwargs(args.controller, args.placement, args.actuator, args.seconds)
        differences = tuning_differences(nominal, config, there="shipped")
        shipped = EnvConfig.from_kwargs(**nominal)
        if is_profile(config.track):  # a section's gains: not the shipped ones
            differences.append(
                f"the profile {env_kw['track']} here, {shipped.track} tracks shipped"
            )
        elif config.track != shipped.track:  # mixed tracks', say: not the shipped ones
            differences.append(f"{config.track} tracks here, {shipped.track} tracks shipped")
        for name in ("spectrum", "speed"):  # another line's gains: not the shipped ones
            here, there = getattr(config.track_options, name), getattr(shipped.track_options, name)
            if here != there:
                differences.append(f"{name} {here} here, {there} shipped")
        if args.seconds != EnvConfig().episode_seconds:  # each starts at rest: other tracks
            differences.append(
                f"{args.seconds:g}-s episodes here, {EnvConfig().episode_seconds:g}-s shipped"
            )
        if config.randomize_params:  # gains for drawn bogies: not the nominal one's
            differences.append("bogies drawn per episode here (randomize_params), none shipped")
        if config.sensor_noise:  # gains for noisy sensors: the shipped ones read ideal ones
            differences.append(f"sensor noise {config.sensor_noise} here, none shipped")
        if differences:
            print(
                "python -m agents.tune: error: --write-gains would replace the shipped gains "
                "(agents/gains/, for the nominal bogie, cost, line and ideal sensors) with gains "
                "for another env "
                f"({'; '.join(differences)}); write them to a folder of their own with "
                "--gains-dir DIR (evaluate.py --gains-dir DIR reads them)",
                file=sys.stderr,
            )
            raise SystemExit(2)
    if args.write_gains:  # before the search, not after it (a traceback, before)
        missing = [f for f in (args.gains_dir, *args.gains_dir.parents) if not f.exists()]
        writable_or_exit("python -m agents.tune", args.gains_dir, "--gains-dir")
        for folder in missing:  # made for the check: the gains' write makes them again
            with contextlib.suppress(OSError):  # another process's file in it meanwhile
                folder.rmdir()
    args.track = env_kw["track"]
    # Another env (tracks, reward weights) is another objective: another study.
    digest = hashlib.sha1(json.dumps(env_kw, sort_keys=True).encode()).hexdigest()[:8]
    study_name = args.study or f"{case}-{Path(args.track).stem}-{digest}"  # (a CSV: its name)
    storage = args.storage
    if storage is None:
        Path("runs/tune").mkdir(parents=True, exist_ok=True)
        storage = f"sqlite:///runs/tune/{study_name}.db"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    seeds = train_seeds(args.episodes, TUNING_SEED_OFFSET)

    def mean_return(controller: Any) -> float:
        return float(np.mean(run_episodes(controller, env_kw, seeds, dense=False).returns))

    def objective(trial: optuna.Trial) -> float:
        fail_dead_trials(trial.study, "python -m agents.tune")  # another worker's, killed
        if trials_taken(trial.study, before=trial.number) >= args.trials:  # full
            trial.set_user_attr("study_full", True)
            trial.study.stop()
            raise optuna.TrialPruned("study complete")
        mark_worker(trial)
        kw = suggest(trial, args.controller, args.placement, args.actuator)
        try:
            controller = build(args.controller, kw, env_kw)
        except ValueError as exc:  # e.g. LQR weights without a stabilising solution
            trial.set_user_attr("unbuildable", str(exc))  # said if no trial finishes
            raise optuna.TrialPruned(str(exc)) from None
        return mean_return(controller)

    def evaluate(params: dict[str, float]) -> float | None:
        kw = kwargs_from_params(args.controller, args.placement, params)
        try:
            controller = build(args.controller, kw, env_kw)
        except ValueError:
            return None
        return mean_return(controller)

    space = search_space(args.controller, args.placement, args.actuator)
    folders = [GAINS_DIR, args.gains_dir]
    starts = starting_points(args.controller, args.placement, args.actuator, folders, space)
    done = stop_when_full(args.trials)
    studies = {}
    kept = f"the finished trials are kept in {storage}: the same command goes on from them"
    with interrupt_exits("python -m agents.tune", kept):
        for name in SAMPLERS:
            study = open_study(storage, f"{study_name}-{name}", make_sampler(name, args.trials))
            fail_dead_trials(study, "python -m agents.tune")  # a search killed: its retry first
            for _, params in starts:
                study.enqueue_trial(params, skip_if_exists=True)
            studies[name] = study
            if (taken := trials_taken(study)) >= args.trials:
                say_full("python -m agents.tune", study, taken, args.trials)
                continue
            if not args.no_progress:
                print(f"{case}: {args.trials} trials of {name}", file=sys.stderr)
            optimize_shared(
                functools.partial(
                    study.optimize,
                    objective,
                    n_trials=args.trials,
                    callbacks=[done],
                    show_progress_bar=not args.no_progress,
                )
            )
        finished = optuna.trial.TrialState.COMPLETE
        unfinished = {n for n, st in studies.items() if all(t.state != finished for t in st.trials)}
        if unfinished == set(studies):  # every trial pruned: no best to keep
            why = sorted(
                {
                    str(t.user_attrs["unbuildable"])
                    for st in studies.values()
                    for t in st.trials
                    if "unbuildable" in t.user_attrs
                }
            )
            print(
                f"python -m agents.tune: error: no trial of {study_name} finished: every "
                f"{args.controller} of the {sum(len(st.trials) for st in studies.values())} "
                "tried could not be built for this env"
                + (f" ({why[0]})" if why else "")
                + "; give more --trials, so that the search reaches gains that work",
                file=sys.stderr,
            )
            raise SystemExit(1)
        for name in unfinished:  # a sampler whose trials were all pruned: the other's
            del studies[name]
        searched = {name: float(st.best_value) for name, st in studies.items()}
        best_sampler = max(studies, key=lambda name: searched[name])
        before = after = searched[best_sampler]
        if set(studies[best_sampler].best_trial.params) != set(space):
            print(
                f"python -m agents.tune: note: the best trial of {study_name}-{best_sampler} "
                "has other parameters than this search (a study of older code): not polished; "
                "delete its database, or name another --study, to tune afresh",
                file=sys.stderr,
            )
        elif args.polish:
            before, after = polish(
                studies[best_sampler], evaluate, space, args.polish, not args.no_progress
            )
    best = studies[best_sampler].best_trial
    kw = kwargs_from_params(args.controller, args.placement, best.params)
    started_from: list[dict[str, Any]] = []
    for path, params in starts:
        values = [t.value for t in studies[best_sampler].trials if t.params == params]
        if values and values[0] is not None:
            started_from.append({"gains": gains_label(path), "mean_return": values[0]})
    result = {
        "controller": args.controller,
        "placement": args.placement,
        "actuator": args.actuator,
        "gains": kw.get("gains", {"weight_scale": kw.get("weight_scale")}),
        "objective": {"mean_return": best.value, "episodes": args.episodes, "track": args.track},
        "env": env_kw,
        "trials": {
            name: len(
                [t for t in st.trials if t.state == finished and "polish" not in t.user_attrs]
            )
            for name, st in studies.items()
        },
        "studies": searched,
        "sampler": best_sampler,
        "started_from": started_from,
        "polish": {"evaluations": args.polish, "from": before, "to": after},
        "command": "python -m agents.tune " + shlex.join(sys.argv[1:] if argv is None else argv),
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d"),
    }
    print(json.dumps(result, indent=2))
    for start in started_from:
        if best.value is not None and best.value <= start["mean_return"]:
            print(
                f"python -m agents.tune: note: no trial beat the gains it started from, "
                f"{start['gains']} (mean return {start['mean_return']:.4g})",
                file=sys.stderr,
            )
    if args.write_gains:
        path = args.gains_dir / gains_file(args.controller, args.placement, args.actuator)
        kept = (  # the search's result is on stdout already, and its trials in the study
            f"the result is the JSON printed above: once there is room, save it as {path}, "
            f"or run the command again (study {study_name!r} in {storage} keeps its trials)"
        )
        with disk_failures_exit("python -m agents.tune", path, lambda: kept):
            write_text_atomic(path, json.dumps(result, indent=2) + "\n")
        print(f"wrote {path}")
    return result


if __name__ == "__main__":
    run_command(main)
