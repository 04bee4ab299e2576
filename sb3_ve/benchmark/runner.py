"""
Running a suite: one run (a ``python -m sb3_ve.train`` process), the matrix on local processes or Ray
tasks, resuming, the folders that hold the results, and rebuilding the derived files from the runs.

Folders:

* experiments go to ``--out`` (default :data:`DEFAULT_OUT`, ``logs/benchmarks/``, ignored by git);
* the committed evidence lives in :data:`RESULTS_DIR` (``benchmarks/results/<suite>/``). Only
  ``save_results=True`` (``--save-results``) writes there, and only the suite's own matrix at its own
  budgets (subsets of its envs, methods and seeds fill part of it); the ``smoke`` suite, another
  ``timesteps``, or methods and seeds the suite does not have are refused. Any other run whose
  folder is under ``benchmarks/results/`` or holds files tracked by git is refused too.

A run is finished when its ``result.json`` exists. A finished run is never run again; it must have
been made with the same settings as the matrix asks for now (the same :class:`RunSpec`), else the
runner stops with an error instead of mixing settings. Each run's small files are committed with
the suite (``.gitignore`` keeps out the models, replay buffers, tensorboard event files and RL Zoo's
per-episode files), so on a fresh clone the committed runs count as finished and only the missing
ones run; :func:`rebuild_suite` regenerates ``results.csv``, ``aggregate.json``, the plots and
``meta.json``'s run list from those small files alone.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from sb3_ve.benchmark.aggregation import aggregate
from sb3_ve.benchmark.suites import METHODS, Suite, check_names, env_slug, get_suite, load_hyperparams, merge, require
from sb3_ve.callbacks import EARLY_STOP_FILE, EVALUATIONS_FILE, read_evaluations

#: default folder of experiments (ignored by git): ``logs/benchmarks/<suite>/``
DEFAULT_OUT = os.path.join("logs", "benchmarks")
#: folder of the committed results (relative to the working directory, the repository root)
RESULTS_DIR = os.path.join("benchmarks", "results")
#: sub-folder of :data:`RESULTS_DIR` with superseded suite versions: ``archive/<suite>-v<version>/``
ARCHIVE = "archive"
BACKENDS = ("local", "ray")
#: files of a run folder that mark it finished / hold its result
RESULT_FILE = "result.json"
#: the repository this package was imported from (None when installed elsewhere)
_REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class RunSpec:
    """
    One run of a matrix, self-contained (a Ray worker needs nothing else).

    :param suite: suite name
    :param method: method name
    :param algo: RL Zoo algorithm
    :param env: env id
    :param seed: seed
    :param timesteps: training steps
    :param hyperparams: the run's complete hyperparameter entry (RL Zoo format)
    :param eval_freq: goal evaluation frequency
    :param eval_episodes: evaluation episodes per task
    :param stop_rule: early-stop rule (``{"metric", "threshold", "evaluations"}``) or None
    :param suite_version: version of the suite definition
    """

    suite: str
    method: str
    algo: str
    env: str
    seed: int
    timesteps: int
    hyperparams: dict[str, Any]
    eval_freq: int
    eval_episodes: dict[str, int]
    stop_rule: dict[str, Any] | None = None
    suite_version: int = 1

    @property
    def key(self) -> str:
        """Relative folder of the run in the suite directory: ``runs/<env>/<method>/seed_<seed>``."""
        return f"runs/{env_slug(self.env)}/{self.method}/seed_{self.seed}"


def build_matrix(
    suite: Suite,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    timesteps: int | None = None,
    within_suite: bool = False,
) -> list[RunSpec]:
    """
    The runs of a suite (or of a selection of it).

    :param suite: the suite
    :param methods: method names (default: each env's methods of the suite)
    :param envs: env ids (default: the suite's); others need entries in the methods' hyperparameter files
    :param seeds: seeds (default: each cell's seeds of the suite)
    :param timesteps: training steps of every run (default: the suite's per-env budgets)
    :param within_suite: only cells of the suite's own matrix (for ``--save-results``): ``methods``,
        ``envs`` and ``seeds`` then select among the suite's cells and names outside them are refused;
        otherwise ``methods`` run on every selected env and ``seeds`` replace every cell's seeds
    :return: one :class:`RunSpec` per (env, method, seed)
    :raises ValueError: for unknown methods, envs without hyperparameters, a non-positive budget, or
        (``within_suite``) a selection outside the suite
    """
    import gymnasium as gym

    import sb3_ve  # noqa: F401  (registers the env ids)

    envs = tuple(envs or suite.envs)
    if methods is not None:
        check_names(methods)
    unregistered = [env for env in envs if env not in gym.registry]
    if unregistered:
        hints = [f"sb3_ve/{env}" for env in unregistered if f"sb3_ve/{env}" in gym.registry]
        hint = f" Did you mean {', '.join(hints)}? sb3-ve's ids carry the sb3_ve/ namespace." if hints else ""
        raise ValueError(
            f"Unknown env id(s) {unregistered}: register them (sb3-ve ids are registered by `import sb3_ve`).{hint}"
        )
    if seeds is not None and not seeds:
        raise ValueError("The matrix needs at least one seed.")
    if timesteps is not None and timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps}.")
    if within_suite:
        outside = [env for env in envs if env not in suite.envs]
        if outside:
            raise ValueError(f"Suite {suite.name!r} has no env(s) {outside}: its envs are {list(suite.envs)}.")
    cells: list[tuple[str, str, tuple[int, ...]]] = []
    for env in envs:
        own = suite.methods_of(env) if env in suite.envs else suite.methods
        if methods is None:
            chosen = own
        elif within_suite:
            chosen = tuple(name for name in methods if name in own)
        else:
            chosen = tuple(methods)
        for name in chosen:
            own_seeds = suite.seeds_of(env, name)
            if seeds is None:
                cell_seeds = own_seeds
            elif within_suite:
                cell_seeds = tuple(seed for seed in seeds if seed in own_seeds)
            else:
                cell_seeds = tuple(seeds)
            if cell_seeds:
                cells.append((env, name, cell_seeds))
    if within_suite:
        unused_methods = sorted(set(methods or ()) - {name for _, name, _ in cells})
        unused_seeds = sorted(set(seeds or ()) - {seed for *_, cell_seeds in cells for seed in cell_seeds})
        if unused_methods or unused_seeds or not cells:
            matrix = "; ".join(f"{env}: {name} seeds {list(s)}" for env, name, s in suite.cells())
            raise ValueError(
                f"The selection (envs {list(envs)}, methods {methods}, seeds {seeds}) is not part of suite "
                f"{suite.name!r} (unused: methods {unused_methods}, seeds {unused_seeds}); --save-results only fills "
                f"the suite's own matrix: {matrix}."
            )
    specs = []
    for env, name, cell_seeds in cells:
        budget = timesteps if timesteps is not None else suite.timesteps.get(env)
        if budget is None:
            raise ValueError(f"Suite {suite.name!r} has no budget for {env!r}: pass --timesteps.")
        method = METHODS[name]
        hyperparams = load_hyperparams(method.algo, env)
        for scope in ("all", method.algo):
            hyperparams = merge(hyperparams, suite.hyperparams.get(scope, {}))
        hyperparams = merge(hyperparams, method.hyperparams)
        hyperparams["n_timesteps"] = int(budget)
        rule = suite.stop_when.get(env)
        for seed in cell_seeds:
            specs.append(
                RunSpec(
                    suite.name,
                    name,
                    method.algo,
                    env,
                    int(seed),
                    int(budget),
                    hyperparams,
                    suite.eval_freq_of(env),
                    dict(suite.eval_episodes),
                    None if rule is None else asdict(rule),
                    suite.version,
                )
            )
    return specs


# ---------------------------------------------------------------------------------------------- one run
def train_command(spec: RunSpec, run_folder: Path) -> list[str]:
    """
    The ``python -m sb3_ve.train`` command of a run.

    :param spec: the run
    :param run_folder: the run's folder (holds ``config.yml``; RL Zoo's log folder is ``zoo/`` in it)
    """
    command = [
        sys.executable,
        "-m",
        "sb3_ve.train",
        "--algo",
        spec.algo,
        "--env",
        spec.env,
        "--seed",
        str(spec.seed),
        "-n",
        str(spec.timesteps),
        "--log-folder",
        str(run_folder / "zoo"),
        "--conf-file",
        str(run_folder / "config.yml"),
        "--num-threads",
        "1",
        "--goal-eval-freq",
        str(spec.eval_freq),
        "--goal-eval-episodes",
        str(spec.eval_episodes.get("random", 100)),
        "--goal-eval-hardest-episodes",
        str(spec.eval_episodes.get("hardest", 10)),
        "--goal-eval-cross-side-episodes",
        str(spec.eval_episodes.get("cross_side", 100)),
        "--no-progress-bar",
    ]
    if spec.stop_rule is not None:
        command += [
            "--goal-eval-stop-metric",
            str(spec.stop_rule["metric"]),
            "--goal-eval-stop-threshold",
            repr(float(spec.stop_rule["threshold"])),
            "--goal-eval-stop-evaluations",
            str(spec.stop_rule["evaluations"]),
        ]
    return command


def execute_run(spec: RunSpec, run_folder: str | Path) -> dict[str, Any]:
    """
    Train one run in ``run_folder`` (emptied first) and read its final evaluation.

    Writes ``config.yml``, ``train.log``, RL Zoo's run directory under ``zoo/`` and ``run.json`` in it.
    Does not write ``result.json`` (the caller does, once the files are in place).

    :param spec: the run
    :param run_folder: its folder
    :return: the result: the spec's fields, ``run_dir`` (relative to ``run_folder``), ``final`` (last
        evaluation row), ``wall_time_s`` (the process), ``train_time_s`` (training without
        evaluation, at the last evaluation), ``stopped_early`` (None or the stop), ``command``, ``spec``,
        ``machine`` (:func:`machine_info`)
    :raises RuntimeError: if training fails (the end of ``train.log`` is in the message)
    """
    yaml = require("yaml")
    run_folder = Path(run_folder).resolve()
    if run_folder.exists():
        shutil.rmtree(run_folder)
    run_folder.mkdir(parents=True)
    (run_folder / "config.yml").write_text(yaml.safe_dump({spec.env: spec.hyperparams}, sort_keys=True))
    command = train_command(spec, run_folder)
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.time()
    with open(run_folder / "train.log", "w") as log:
        process = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=environment, check=False)
    wall_time = time.time() - start
    if process.returncode != 0:
        tail = (run_folder / "train.log").read_text()[-3000:]
        raise RuntimeError(f"Run {spec.key} failed (exit code {process.returncode}); end of its train.log:\n{tail}")
    run_dirs = sorted((run_folder / "zoo" / spec.algo).glob(f"{env_slug(spec.env)}_*"))
    if len(run_dirs) != 1 or not (run_dirs[0] / EVALUATIONS_FILE).is_file():
        raise RuntimeError(f"Run {spec.key}: expected one RL Zoo run directory with {EVALUATIONS_FILE}, found {run_dirs}.")
    run_dir = run_dirs[0]
    info = {
        "suite": spec.suite,
        "suite_version": spec.suite_version,
        "method": spec.method,
        "algo": spec.algo,
        "env": spec.env,
        "seed": spec.seed,
        "timesteps": spec.timesteps,
    }
    (run_dir / "run.json").write_text(json.dumps(info, indent=2))
    evaluations = read_evaluations(run_dir)
    final = {key: float(values[-1]) for key, values in evaluations.items()}
    stop_file = run_dir / EARLY_STOP_FILE
    return {
        **info,
        "run_dir": str(run_dir.relative_to(run_folder)),
        "final": final,
        "wall_time_s": wall_time,
        "train_time_s": final.get("train_time_s"),
        "stopped_early": json.loads(stop_file.read_text()) if stop_file.is_file() else None,
        "command": shlex.join(command),
        "spec": asdict(spec),
        "machine": machine_info(),
    }


def machine_info() -> dict[str, Any]:
    """
    The machine a run trained on, for reading its seconds: wall-clock times compare only between runs of one
    kind of machine and load (a later sitting may get another VM).

    :return: ``cpu`` (the CPU model, from ``/proc/cpuinfo`` where there is one), ``cpus`` (logical CPUs),
        ``platform`` and ``load_average`` (1, 5 and 15 minutes, taken when the run ends: the 15-minute value
        tells how many processes shared the machine; None where the OS has none)
    """
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        load: list[float] | None = [round(value, 2) for value in os.getloadavg()]
    except OSError:
        load = None
    return {"cpu": cpu, "cpus": os.cpu_count(), "platform": platform.platform(), "load_average": load}


def _ray_task(spec_fields: dict[str, Any]) -> tuple[dict[str, Any], bytes]:
    """Ray task: run in a temporary folder of the worker, return the result and the folder as a .tar.gz."""
    spec = RunSpec(**spec_fields)
    with tempfile.TemporaryDirectory(prefix="sb3_ve_run_") as tmp:
        folder = Path(tmp) / "run"
        result = execute_run(spec, folder)
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w:gz") as archive:
            archive.add(folder, arcname=".")
        return result, buffer.getvalue()


# ---------------------------------------------------------------------------------------------- folders
def git_info(path: str | Path | None = None) -> dict[str, Any] | None:
    """
    The git commit of a working tree and whether it had uncommitted changes.

    Changes under :data:`RESULTS_DIR` (new and modified files) do not count: they are the runs a suite is
    adding and its ``meta.json`` (committed after they finish), not changes to the code that produces them.

    :param path: a folder of the working tree (default: the repository of this package)
    :return: ``{"commit", "dirty"}``, or None outside a git working tree
    """
    root = Path(path) if path is not None else _REPO
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=all"], cwd=root, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    results = Path(RESULTS_DIR).as_posix() + "/"
    changes = [line for line in status.splitlines() if line and not line[3:].startswith(results)]
    return {"commit": commit, "dirty": bool(changes)}


def result_file_header(**fields: Any) -> dict[str, Any]:
    """
    What every benchmark result file starts with: the command that wrote it, the commit and whether the
    tree was dirty (:func:`git_info`), the torch and Python versions, then ``fields``.

    :param fields: the script's own settings (timing rule, sizes, ...)
    :return: the header, to be written before the file's rows
    """
    git = git_info() or {}
    return {
        "command": shlex.join(getattr(sys, "orig_argv", sys.argv)),
        "commit": git.get("commit"),
        "dirty": git.get("dirty"),
        "torch": metadata.version("torch"),
        "python": platform.python_version(),
        **fields,
    }


def versions() -> dict[str, Any]:
    """Python, platform, the relevant package versions and the git commit of the package's working tree."""
    packages = [
        "sb3-ve",
        "stable-baselines3",
        "sb3-contrib",
        "rl_zoo3",
        "torch",
        "gymnasium",
        "gymnasium-robotics",
        "mujoco",
        "nflows",
        "numpy",
        "matplotlib",
        "ray",
    ]
    found: dict[str, str | None] = {}
    for package in packages:
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "packages": found,
        "git": git_info(),
    }


def _committed_roots() -> list[Path]:
    roots = {Path(RESULTS_DIR).resolve()}
    if (_REPO / RESULTS_DIR).is_dir():
        roots.add((_REPO / RESULTS_DIR).resolve())
    return sorted(roots)


def _tracked_by_git(folder: Path) -> bool:
    if not folder.exists():
        return False
    try:
        listed = subprocess.run(["git", "ls-files", "--", "."], cwd=folder, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return False
    return bool(listed.strip())


def is_committed_folder(folder: str | Path) -> bool:
    """
    Whether a folder holds committed results: it is under ``benchmarks/results/`` (of the working
    directory or of this package's repository) or it holds files tracked by git.

    :param folder: a suite folder
    """
    folder = Path(folder).resolve()
    if any(folder == root or root in folder.parents for root in _committed_roots()):
        return True
    return _tracked_by_git(folder)


def _folder_version(suite_dir: Path) -> int | None:
    """Suite version of the results in a folder (a legacy aggregate without one is version 1), None if empty."""
    for name in ("aggregate.json", "meta.json"):
        path = suite_dir / name
        if path.is_file():
            data = json.loads(path.read_text())
            return int(data.get("suite_version", 1))
    return None


def suite_folder(
    suite: Suite,
    out: str | Path = DEFAULT_OUT,
    save_results: bool = False,
    results_dir: str | Path = RESULTS_DIR,
    timesteps: int | None = None,
    envs: Sequence[str] | None = None,
) -> Path:
    """
    The folder a suite writes into, after the checks that protect the committed results.

    :param suite: the suite
    :param out: experiments root (without ``save_results``)
    :param save_results: write into the committed folder ``<results_dir>/<suite>/``
    :param results_dir: root of the committed results
    :param timesteps: the ``--timesteps`` asked for (refused with ``save_results`` unless it is the budget)
    :param envs: the envs asked for (their budgets are the ones compared)
    :return: the suite folder (not created)
    :raises ValueError: for a write into committed results without ``save_results``, a save of a suite
        that is not saveable or at other budgets, or a committed folder of another suite version
    """
    if not save_results:
        suite_dir = Path(out).resolve() / suite.name
        if is_committed_folder(suite_dir):
            raise ValueError(
                f"{suite_dir} holds committed benchmark results: a run without --save-results never writes there. "
                f"Experiment in another --out (default {DEFAULT_OUT}/), or pass --save-results to add runs of the "
                "suite at its own budgets."
            )
        return suite_dir
    if not suite.saveable:
        raise ValueError(
            f"Suite {suite.name!r} is not saved to the committed results (it is for tests, with toy budgets): drop "
            f"--save-results; its runs go to --out (default {DEFAULT_OUT}/)."
        )
    if timesteps is not None:
        differing = {env: suite.timesteps[env] for env in (envs or suite.envs) if suite.timesteps.get(env) != timesteps}
        if differing:
            budgets = ", ".join(f"{env} {steps:,}" for env, steps in differing.items())
            raise ValueError(
                f"--timesteps {timesteps:,} differs from suite {suite.name!r}'s budget ({budgets}): committed results "
                f"are made at the suite's own budgets only. Drop --timesteps to run at the budget, or drop "
                f"--save-results to experiment in --out (default {DEFAULT_OUT}/)."
            )
    suite_dir = Path(results_dir).resolve() / suite.name
    _require_suite_version(suite, suite_dir, results_dir)
    return suite_dir


def _require_suite_version(suite: Suite, suite_dir: Path, results_dir: str | Path) -> None:
    """Refuse a folder that holds results of another version of the suite (they must be archived first)."""
    found = _folder_version(suite_dir) if suite_dir.is_dir() else None
    if found is not None and found != suite.version:
        archive = Path(results_dir) / ARCHIVE / f"{suite.name}-v{found}"
        raise ValueError(
            f"{suite_dir} holds results of suite {suite.name!r} version {found}, the suite is now version "
            f"{suite.version}: archive them first (git mv {Path(results_dir) / suite.name} {archive}), so that the old "
            "results are kept and labelled as such."
        )


def _normalized(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _difference(name: str, there: Any, now: Any) -> str:
    if isinstance(there, dict) and isinstance(now, dict):  # name the differing entries only
        keys = sorted(key for key in set(there) | set(now) if there.get(key) != now.get(key))
        return "; ".join(_difference(f"{name}.{key}", there.get(key), now.get(key)) for key in keys)
    return f"{name}: {there!r} there, {now!r} now"


#: hyperparameters that the shipped files name only since some runs were committed, with the value those runs had
#: (the code's default then): a finished run whose recorded hyperparameters lack one of them was made with that value.
#: ``subgoal_train_freq``: VESAC trained pi^h on every step (1) until its default became 2; ``ris.yml`` now says 1.
SETTINGS_ADDED_LATER: dict[str, Any] = {"subgoal_train_freq": 1}


def _made_hyperparams(made: dict[str, Any], wanted: dict[str, Any]) -> dict[str, Any]:
    """
    A finished run's recorded hyperparameters in today's spelling: VESAC's arguments that moved into keyword dicts
    (:func:`sb3_ve.vesac.vesac.nest_moved_parameters`), and the :data:`SETTINGS_ADDED_LATER` that ``wanted`` names at
    the value they had.
    """
    from sb3_ve.vesac.vesac import MOVED_PARAMETERS, nest_moved_parameters

    made = nest_moved_parameters(made)
    for key, value in SETTINGS_ADDED_LATER.items():
        where = MOVED_PARAMETERS.get(key)
        if where is None and key in wanted and key not in made:
            made[key] = value
        elif where is not None and key in (wanted.get(where) or {}) and key not in (made.get(where) or {}):
            made[where] = {key: value, **(made.get(where) or {})}
    return made


def check_finished_run(suite_dir: Path, spec: RunSpec) -> bool:
    """
    Whether a run is finished (has its ``result.json``) with the settings of ``spec``.

    :param suite_dir: the suite folder
    :param spec: the run the matrix asks for
    :return: True for a finished run (never run again), False for a missing or unfinished one
    :raises ValueError: for a finished run made with other settings (the fields that differ are named)
    """
    path = suite_dir / spec.key / RESULT_FILE
    if not path.is_file():
        return False
    result = json.loads(path.read_text())
    wanted = _normalized(asdict(spec))
    made = result.get("spec")
    if made is None:  # results of sb3-ve before the spec was recorded: compare what they have
        made = {**wanted, "timesteps": result.get("timesteps"), "suite_version": result.get("suite_version", 1)}
    if isinstance(made.get("hyperparams"), dict) and isinstance(wanted.get("hyperparams"), dict):
        made = {**made, "hyperparams": _made_hyperparams(made["hyperparams"], wanted["hyperparams"])}
    differing = sorted(key for key in wanted if key != "suite" and made.get(key) != wanted[key])
    if differing:
        details = "; ".join(_difference(key, made.get(key), wanted[key]) for key in differing)
        raise ValueError(
            f"The finished run {path.parent} was made with other settings ({details}). Results of different settings "
            "are not mixed: delete that run folder to rerun it, or use another --out."
        )
    return True


def read_results(suite_dir: str | Path, evaluations: bool = True) -> list[dict[str, Any]]:
    """
    The finished runs of a suite folder (every ``runs/*/*/seed_*/result.json``).

    :param suite_dir: the suite folder
    :param evaluations: also read each run's ``evaluations.csv`` (as ``"evaluations"``, for the time to solve)
    :return: the results, each with ``run_key`` (its folder relative to ``suite_dir``)
    :raises FileNotFoundError: for a finished run without its ``evaluations.csv`` (the file is named)
    """
    suite_dir = Path(suite_dir)
    results = []
    for path in sorted(suite_dir.glob(f"runs/*/*/seed_*/{RESULT_FILE}")):
        result = json.loads(path.read_text())
        result["run_key"] = path.parent.relative_to(suite_dir).as_posix()
        if evaluations:
            csv_path = path.parent / result["run_dir"] / EVALUATIONS_FILE
            if not csv_path.is_file():
                raise FileNotFoundError(
                    f"{csv_path} is missing: the finished run {path.parent} cannot be aggregated without it "
                    "(commit it with the run, or delete the run folder to rerun it)."
                )
            result["evaluations"] = read_evaluations(csv_path)
        results.append(result)
    return results


def _write_results_csv(path: Path, results: Sequence[Mapping[str, Any]]) -> None:
    finals = sorted({key for result in results for key in result["final"]} - {"timesteps", "train_time_s"})
    columns = [
        "env",
        "method",
        "seed",
        "timesteps",
        "wall_time_s",
        "train_time_s",
        "stopped_early_at",
        "run_dir",
        "commit",
        *finals,
    ]
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for result in sorted(results, key=lambda r: (r["env"], r["method"], r["seed"])):
            stopped = result.get("stopped_early") or {}
            writer.writerow(
                {
                    **{key: result.get(key) for key in columns[:6]},
                    "stopped_early_at": stopped.get("timesteps", ""),
                    "run_dir": result["run_key"] + "/" + result["run_dir"],
                    "commit": (result.get("git") or {}).get("commit", ""),
                    **{key: value for key, value in result["final"].items() if key in finals},
                }
            )


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _command() -> str:
    return shlex.join(getattr(sys, "orig_argv", sys.argv))


def _read_meta(suite_dir: Path) -> dict[str, Any]:
    path = suite_dir / "meta.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def merge_invocations(ours: Sequence[Mapping[str, Any]], on_disk: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """
    The invocations of a suite folder after this one: ours (read when it started, plus its own) and those
    that other invocations, run side by side, wrote to ``meta.json`` meanwhile; ordered by start time.

    :param ours: this invocation's list (its own entry last)
    :param on_disk: the list in ``meta.json`` now
    :return: every invocation once (identified by command and start time): ours wins, but never with a copy that
        lacks the ``"finished"`` of the other (another invocation side by side, which started before ours and
        finished meanwhile, is in ours only as it was when ours started)
    """
    merged: dict[tuple[Any, Any], dict[str, Any]] = {}
    for entry in (*on_disk, *ours):
        key = (entry.get("command"), entry.get("started"))
        if key not in merged or "finished" in entry or "finished" not in merged[key]:
            merged[key] = dict(entry)
    return sorted(merged.values(), key=lambda entry: str(entry.get("started", "")))


def _write_meta(suite_dir: Path, meta: Mapping[str, Any]) -> None:
    (suite_dir / "meta.json").write_text(json.dumps(meta, indent=2, default=str))


def _run_provenance(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    return {
        result["run_key"]: {
            "commit": (result.get("git") or {}).get("commit"),
            "dirty": (result.get("git") or {}).get("dirty"),
            "command": result.get("benchmark_command"),
            "finished": result.get("finished"),
            "cpu": (result.get("machine") or {}).get("cpu"),
        }
        for result in sorted(results, key=lambda r: r["run_key"])
    }


def _derive(suite: Suite, suite_dir: Path, plots: bool) -> dict[str, Any]:
    """results.csv, aggregate.json and the plots from every finished run of the folder."""
    results = read_results(suite_dir)
    versions_found = sorted({int(result.get("suite_version", 1)) for result in results})
    if any(version != suite.version for version in versions_found):
        raise ValueError(
            f"{suite_dir} holds runs of suite version(s) {versions_found}, the suite is version {suite.version}: "
            f"archive the old results (under {ARCHIVE}/{suite.name}-v<version>/) or use another folder."
        )
    _write_results_csv(suite_dir / "results.csv", results)
    summary = aggregate(suite, results)
    (suite_dir / "aggregate.json").write_text(json.dumps(summary, indent=2))
    if plots and results:
        from sb3_ve.benchmark.plotting import plot_suite

        plot_suite(suite, results, summary, suite_dir / "plots")
    summary["runs"] = results
    return summary


def rebuild_suite(
    suite: str | Suite,
    out: str | Path = DEFAULT_OUT,
    save_results: bool = False,
    results_dir: str | Path = RESULTS_DIR,
    plots: bool = True,
) -> dict[str, Any]:
    """
    Regenerate ``results.csv``, ``aggregate.json``, the plots and ``meta.json``'s run list of a suite
    folder from its finished runs' small files (``result.json``, ``evaluations.csv``); nothing is run.

    :param suite: suite name or :class:`Suite`
    :param out: experiments root (without ``save_results``)
    :param save_results: rebuild the committed folder ``<results_dir>/<suite>/``
    :param results_dir: root of the committed results
    :param plots: write the plots
    :return: the aggregate (with ``"runs"``: the results it was made from)
    :raises ValueError: for a folder without finished runs, or the refusals of :func:`suite_folder`
    """
    suite = get_suite(suite) if isinstance(suite, str) else suite
    suite_dir = suite_folder(suite, out, save_results, results_dir)
    if not any(suite_dir.glob(f"runs/*/*/seed_*/{RESULT_FILE}")):
        raise ValueError(f"{suite_dir} holds no finished run (runs/*/*/seed_*/{RESULT_FILE}): nothing to rebuild.")
    meta = _read_meta(suite_dir)
    summary = _derive(suite, suite_dir, plots)
    meta.setdefault("invocations", []).append({"command": _command(), "started": _now(), "action": "rebuild", "launched": []})
    meta.update(
        {
            "suite_version": suite.version,
            "suite": asdict(suite),
            "runs": _run_provenance(summary["runs"]),
            "rebuilt": _now(),
        }
    )
    _write_meta(suite_dir, meta)
    return summary


#: what the cost of a cell's missing runs is estimated from, in this order: finished runs that share these fields
ESTIMATE_BASES = {"cell": ("env", "method"), "algo on env": ("env", "algo"), "method": ("method",), "algo": ("algo",)}


def suite_status(
    suite: str | Suite,
    out: str | Path = DEFAULT_OUT,
    save_results: bool = False,
    results_dir: str | Path = RESULTS_DIR,
) -> dict[str, Any]:
    """
    What a suite folder holds of the suite's matrix, cell by cell; nothing is run or written.

    The cost of a cell's missing runs is estimated from finished runs of the folder, as their median
    wall-clock seconds (evaluations included) per env step trained times the cell's budget: from the
    cell's own runs, else the same algorithm's on the same env, else the same method's on another env,
    else the same algorithm's anywhere (``estimated_from`` says which). Early stops are not foreseen, so
    for envs with a stop rule the estimate is an upper bound.

    :param suite: suite name or :class:`Suite`
    :param out: experiments root (without ``save_results``)
    :param save_results: the committed folder ``<results_dir>/<suite>/``
    :param results_dir: root of the committed results
    :return: ``{"suite", "version", "folder", "cells": [...]}``, a cell being ``{"env", "method", "algo",
        "timesteps", "finished", "missing", "other_settings", "wall_time_s", "commits", "missing_s",
        "estimated_from"}``: seeds with a ``result.json`` of the matrix's settings, seeds without one,
        seeds whose ``result.json`` was made with other settings (the runner refuses to resume those),
        the finished runs' wall-clock seconds and commits, the estimate for the seeds still to run (None
        without any finished run to estimate from) and its basis (``"cell"``, ``"algo on env"``,
        ``"method"``, ``"algo"``)
    :raises ValueError: for a folder of another suite version
    """
    suite = get_suite(suite) if isinstance(suite, str) else suite
    root = Path(results_dir) if save_results else Path(out)
    suite_dir = root.resolve() / suite.name
    _require_suite_version(suite, suite_dir, root)
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    rates: list[dict[str, Any]] = []  # env, method, algo and seconds per env step of the finished runs
    for spec in build_matrix(suite, within_suite=save_results):
        cell = cells.setdefault(
            (spec.env, spec.method),
            {"env": spec.env, "method": spec.method, "algo": spec.algo, "timesteps": spec.timesteps, "finished": [],
             "missing": [], "other_settings": [], "wall_time_s": [], "commits": []},
        )  # fmt: skip
        try:
            finished = check_finished_run(suite_dir, spec)
        except ValueError:
            cell["other_settings"].append(spec.seed)
            continue
        if not finished:
            cell["missing"].append(spec.seed)
            continue
        result = json.loads((suite_dir / spec.key / RESULT_FILE).read_text())
        cell["finished"].append(spec.seed)
        wall = float(result.get("wall_time_s", math.nan))
        cell["wall_time_s"].append(wall)
        trained = float((result.get("final") or {}).get("timesteps") or spec.timesteps)
        if math.isfinite(wall) and trained > 0:
            rates.append({"env": spec.env, "method": spec.method, "algo": spec.algo, "rate": wall / trained})
        commit = (result.get("git") or {}).get("commit")
        if commit and commit not in cell["commits"]:
            cell["commits"].append(commit)
    for cell in cells.values():
        todo = len(cell["missing"]) + len(cell["other_settings"])
        cell["missing_s"], cell["estimated_from"] = (None if todo else 0.0), None
        if not todo:
            continue
        for basis, keys in ESTIMATE_BASES.items():
            chosen = [run["rate"] for run in rates if all(run[key] == cell[key] for key in keys)]
            if chosen:
                cell["missing_s"] = float(statistics.median(chosen)) * cell["timesteps"] * todo
                cell["estimated_from"] = basis
                break
    return {"suite": suite.name, "version": suite.version, "folder": str(suite_dir), "cells": list(cells.values())}


# ---------------------------------------------------------------------------------------------- matrix
def is_finished(suite_dir: Path, spec: RunSpec) -> bool:
    """
    Whether a run has its ``result.json`` (it is then never run again).

    :param suite_dir: the suite folder
    :param spec: the run
    """
    return (suite_dir / spec.key / RESULT_FILE).is_file()


def _finish(suite_dir: Path, spec: RunSpec, result: dict[str, Any], provenance: Mapping[str, Any]) -> None:
    (suite_dir / spec.key / RESULT_FILE).write_text(json.dumps({**result, **provenance, "finished": _now()}, indent=2))


def _report(done: int, total: int, result: Mapping[str, Any], metrics: Sequence[str]) -> None:
    scores = " ".join(f"{m}={result['final'][m]:.2f}" for m in metrics if m in result["final"])
    stopped = result.get("stopped_early")
    note = f", stopped early at {stopped['timesteps']:,}" if stopped else ""
    print(
        f"[{done}/{total}] {result['env']} {result['method']} seed {result['seed']}: {scores} "
        f"({result['wall_time_s']:.0f} s{note})",
        flush=True,
    )


def _run_local(
    specs: Sequence[RunSpec], suite_dir: Path, jobs: int, metrics: Sequence[str], provenance: Mapping[str, Any]
) -> list[str]:
    failures = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(execute_run, spec, suite_dir / spec.key): spec for spec in specs}
        for done, future in enumerate(as_completed(futures), 1):
            spec = futures[future]
            try:
                result = future.result()
            except Exception as error:  # report every failure, keep the other runs going
                failures.append(f"{spec.key}: {error}")
                print(f"[{done}/{len(specs)}] FAILED {spec.key}: {error}", file=sys.stderr, flush=True)
                continue
            _finish(suite_dir, spec, result, provenance)
            _report(done, len(specs), result, metrics)
    return failures


def _run_ray(
    specs: Sequence[RunSpec],
    suite_dir: Path,
    jobs: int,
    metrics: Sequence[str],
    address: str | None,
    provenance: Mapping[str, Any],
) -> list[str]:
    try:
        import ray
    except ImportError as error:
        raise ImportError("--backend ray needs Ray: pip install 'sb3-ve[ray]'.") from error
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=jobs)
    task = ray.remote(num_cpus=1)(_ray_task)
    pending = {task.remote(asdict(spec)): spec for spec in specs}
    failures = []
    done = 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        spec = pending.pop(ready[0])
        done += 1
        try:
            result, archive = ray.get(ready[0])
        except Exception as error:  # a failed task: report it, keep the others going
            failures.append(f"{spec.key}: {error}")
            print(f"[{done}/{len(specs)}] FAILED {spec.key}: {error}", file=sys.stderr, flush=True)
            continue
        folder = suite_dir / spec.key
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
            if hasattr(tarfile, "data_filter"):  # Python >= 3.10.12 / 3.11.4: refuse paths outside the folder
                tar.extractall(folder, filter="data")
            else:  # pragma: no cover
                tar.extractall(folder)
        _finish(suite_dir, spec, result, provenance)
        _report(done, len(specs), result, metrics)
    return failures


def run_suite(
    suite: str | Suite,
    out: str | Path = DEFAULT_OUT,
    jobs: int | None = None,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    timesteps: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    plots: bool = True,
    save_results: bool = False,
    results_dir: str | Path = RESULTS_DIR,
) -> dict[str, Any]:
    """
    Run (or resume) a matrix and write its results, aggregate, plots and metadata.

    Finished runs (with a ``result.json``, made with the same settings) are skipped; unfinished ones
    are deleted and rerun. ``results.csv``, ``aggregate.json`` and the plots cover every finished
    run of the folder, also those of earlier invocations with other selections.

    :param suite: suite name or :class:`Suite`
    :param out: experiments root; the suite writes into ``<out>/<suite>/`` (never into committed results)
    :param jobs: runs in parallel (default: the number of cores); each run uses one torch thread
    :param methods: method names (default: the suite's)
    :param envs: env ids (default: the suite's)
    :param seeds: seeds (default: the suite's)
    :param timesteps: training steps of every run (default: the suite's budgets)
    :param backend: ``"local"`` (parallel local processes) or ``"ray"`` (one Ray task per run)
    :param ray_address: Ray cluster address (``"auto"``, ``"ray://host:10001"``); None with the ``ray``
        backend uses the running Ray instance, or starts a local one with ``jobs`` CPUs
    :param plots: write the plots
    :param save_results: run in (and resume from) the committed folder ``<results_dir>/<suite>/``: only
        the suite's own matrix at its own budgets (see :func:`suite_folder`)
    :param results_dir: root of the committed results
    :return: the aggregate (also in ``aggregate.json``), with ``"launched"``: the runs run this time
    :raises ValueError: for a refused selection or folder (before anything is written)
    :raises RuntimeError: if runs failed (after the others finished; their results are kept)
    """
    suite = get_suite(suite) if isinstance(suite, str) else suite
    if backend not in BACKENDS:
        raise ValueError(f"Unknown backend {backend!r}: expected one of {BACKENDS}.")
    jobs = jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}.")
    suite_dir = suite_folder(suite, out, save_results, results_dir, timesteps, envs)
    specs = build_matrix(suite, methods, envs, seeds, timesteps, within_suite=save_results)
    todo = [spec for spec in specs if not check_finished_run(suite_dir, spec)]
    suite_dir.mkdir(parents=True, exist_ok=True)
    command = _command()
    info = versions()
    provenance = {"benchmark_command": command, "git": info["git"]}
    meta = _read_meta(suite_dir)
    # A suite can be filled by several invocations (resumes, or env/seed subsets run side by side):
    # keep every one of them, with the commit and the runs it launched.
    history = list(meta.get("invocations", []))
    history.append({"command": command, "started": _now(), "commit": info["git"], "launched": [spec.key for spec in todo]})
    meta.update(
        {
            "command": command,
            "invocations": history,
            "started": history[-1]["started"],
            "suite": asdict(suite),
            "suite_version": suite.version,
            "saved_results": save_results,
            "selection": {"methods": methods, "envs": envs, "seeds": seeds, "timesteps": timesteps},
            "backend": backend,
            "jobs": jobs,
            "versions": info,
        }
    )
    _write_meta(suite_dir, meta)
    print(
        f"Suite {suite.name}: {len(specs)} runs, {len(specs) - len(todo)} finished, "
        f"{len(todo)} to run ({backend}, {jobs} jobs) in {suite_dir}."
    )
    if backend == "local":
        failures = _run_local(todo, suite_dir, jobs, suite.metrics, provenance)
    else:
        failures = _run_ray(todo, suite_dir, jobs, suite.metrics, ray_address, provenance)
    summary = _derive(suite, suite_dir, plots)
    meta["runs"] = _run_provenance(summary.pop("runs"))
    meta["finished"] = _now()
    meta["failures"] = failures
    history[-1]["finished"] = meta["finished"]
    # invocations side by side (subsets of one suite) each rewrite meta.json: keep those written meanwhile
    meta["invocations"] = merge_invocations(history, _read_meta(suite_dir).get("invocations", []))
    _write_meta(suite_dir, meta)
    summary["launched"] = len(todo)
    if save_results and todo:
        print(f"Commit the new runs' small files with the suite: git add {suite_dir} (.gitignore keeps the heavy files out).")
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (rerun the same command to retry them):\n" + "\n".join(failures))
    return summary
