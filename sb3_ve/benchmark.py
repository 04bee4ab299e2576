"""
Benchmark runner: a method x env x seed matrix of ``python -m sb3_ve.train`` runs, with aggregation and plots.

Usage::

    python -m sb3_ve.benchmark --suite pointmaze                  # all of it, --jobs = number of cores
    python -m sb3_ve.benchmark --suite stitch-u --seeds 0 1 --jobs 2
    python -m sb3_ve.benchmark --suite antmaze-u --timesteps 50000 --methods ve sac_her
    python -m sb3_ve.benchmark --suite pointmaze --backend ray --ray-address auto   # on a Ray cluster
    python -m sb3_ve.benchmark --table                            # Markdown table of every aggregate.json
    python -m sb3_ve.benchmark --table --update-readme README.md  # ... also written into the README's results section
    python -m sb3_ve.benchmark --list                             # suites and methods

Each run is a separate process (``python -m sb3_ve.train``, one torch thread) with RL Zoo's loop, the
hyperparameter file entry of its method's algorithm (``sb3_ve/hyperparams/<algo>.yml``) plus the
method's and the suite's overrides, and the goal evaluation (:class:`~sb3_ve.callbacks.GoalEvalCallback`).

Methods (:data:`METHODS`): ``sac_her`` (SB3 SAC + HerReplayBuffer), ``ve`` (VESAC), ``ve_uniform``
(virtual goals without the curriculum, ``virtual_goal_selection="uniform"``), ``ve_no_imitation``
(``imitation_coef=0``: the VE buffer only).

Suites (:data:`SUITES`) with the CPU-sized budgets that produced the committed results (override with
``--timesteps``). All but ``smoke`` run at the "CPU scale" (:data:`CPU_SCALE`): batch 128 and
[128, 128] networks instead of the hyperparameter files' 256 and [256, 256] (paper: 2048 and larger
networks), because VESAC trains at ~49 env steps/s there against ~22 at batch 256 (SB3 SAC+HER: ~131
and ~60; measured on the 2-core VM, one torch thread each):

* ``pointmaze``: point mass on U, S, W, Pi (xy goals), ``sac_her`` and ``ve`` x 3 seeds, 10k steps on U
  and 15k on S, W, Pi; 50 random-task and 10 hardest-task episodes every 5k steps.
* ``stitch-u``: constrained point-mass U-maze (same-side training tasks, paper Fig. 8), all 4 methods
  x 3 seeds, 15k steps; cross-side and hardest-task success, 100 random, 10 hardest and 100
  cross-side episodes every 5k steps.
* ``antmaze-u``: AntMaze U with full-state goals, ``ve`` and ``sac_her`` x 1 seed, 100k steps
  (paper: 150k, 5 seeds); 50 random and 10 hardest episodes every 25k steps.
* ``smoke``: PointMaze U with 50-step episodes, tiny networks and batches, 400 steps, ``sac_her`` and
  ``ve`` x 2 seeds; for tests (well under a minute).

The paper evaluates on 100 random tasks; ``pointmaze`` and ``antmaze-u`` use 50 to fit the budget.
The ablations ``ve_uniform`` and ``ve_no_imitation`` run on ``stitch-u``, where the question they
answer (does stitching need the curriculum, the imitation?) is asked; ``--methods`` adds them
elsewhere.

Everything goes under ``<out>/<suite>/`` (``--out`` defaults to ``benchmarks/results``):

* ``runs/<env>/<method>/seed_<seed>/``: the run's ``config.yml`` (its hyperparameters), ``train.log``,
  RL Zoo's run directory ``zoo/<algo>/<env>_1/`` (model, ``evaluations.csv``, ``progress.csv``,
  tensorboard logs, ``run.json``) and ``result.json``, written last: a run with a ``result.json`` is
  finished and is not run again; an unfinished one is deleted and rerun;
* ``results.csv``: one row per finished run with its final evaluation;
* ``aggregate.json``: per env, method and metric the mean over seeds of the final evaluation and its
  95 % percentile-bootstrap interval;
* ``plots/<metric>.png``: learning curves (:func:`sb3_ve.plot.plot_learning_curves`);
* ``meta.json``: the exact command, the settings, the package versions and the git commit.

Ray (``--backend ray``, ``pip install 'sb3-ve[ray]'``): each run is a Ray task of one CPU that trains in
a temporary folder of its worker and returns the folder as an archive, which the driver unpacks into
the same layout; so no shared file system is needed, but every node needs sb3-ve and its dependencies
installed (the same versions). ``--ray-address auto`` joins a running cluster; without an address a
local Ray instance with ``--jobs`` CPUs is started. Resuming works the same way (finished runs are
those with a ``result.json`` on the driver).
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_ve.callbacks import EVALUATIONS_FILE

#: folder of the shipped hyperparameter files
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
DEFAULT_OUT = os.path.join("benchmarks", "results")
BACKENDS = ("local", "ray")
#: bootstrap resamples of the confidence intervals
N_BOOTSTRAP = 10_000


@dataclass(frozen=True)
class Method:
    """
    A method of the benchmark: an algorithm with its hyperparameter file and overrides.

    :param name: method name (``--methods``)
    :param algo: RL Zoo algorithm (``sac`` or ``vesac``); its entries are read from ``<algo>.yml``
    :param hyperparams: overrides of the file's entry; mappings (``replay_buffer_kwargs``, ...) are merged key by key
    :param description: one line for ``--list`` and the table
    """

    name: str
    algo: str
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""


METHODS: dict[str, Method] = {
    method.name: method
    for method in (
        Method("sac_her", "sac", {}, "SB3 SAC + HerReplayBuffer (sac.yml)"),
        Method("ve", "vesac", {}, "VESAC: virtual goals, curriculum, subgoal imitation (vesac.yml)"),
        Method(
            "ve_uniform",
            "vesac",
            {"replay_buffer_kwargs": {"virtual_goal_selection": "uniform"}},
            "VESAC without the curriculum (uniform virtual goals)",
        ),
        Method(
            "ve_no_imitation",
            "vesac",
            {"imitation_coef": 0.0},
            "VESAC without imitation (imitation_coef=0): the VE buffer only",
        ),
    )
}


@dataclass(frozen=True)
class Suite:
    """
    A benchmark matrix and its budgets.

    :param name: suite name (``--suite``)
    :param description: one line for ``--list``
    :param envs: env ids
    :param methods: method names (:data:`METHODS`)
    :param seeds: seeds
    :param timesteps: env id -> training steps (CPU-sized defaults)
    :param metrics: evaluation columns that are aggregated and plotted
    :param eval_freq: goal evaluation every this many steps
    :param eval_freqs: env id -> evaluation frequency, where it differs from ``eval_freq``
    :param eval_episodes: evaluation episodes per task (``random``, ``hardest``, ``cross_side``)
    :param hyperparams: algo (or ``"all"``) -> overrides for every run of the suite, merged like a method's
    """

    name: str
    description: str
    envs: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    timesteps: Mapping[str, int]
    metrics: tuple[str, ...]
    eval_freq: int = 5_000
    eval_freqs: Mapping[str, int] = field(default_factory=dict)
    eval_episodes: Mapping[str, int] = field(default_factory=lambda: {"random": 100, "hardest": 10, "cross_side": 100})
    hyperparams: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


_POINT_MAZES = tuple(f"sb3_ve/PointMaze-{maze}-v0" for maze in ("U", "S", "W", "Pi"))
_ALL_METHODS = ("sac_her", "ve", "ve_uniform", "ve_no_imitation")

#: Overrides of the benchmark suites (but ``smoke``): batch 128 and [128, 128] networks, to fit CPU budgets.
CPU_SCALE: dict[str, dict[str, Any]] = {
    "all": {"batch_size": 128, "policy_kwargs": {"net_arch": [128, 128]}},
    "vesac": {"subgoal_net_arch": [128, 128]},
}

SUITES: dict[str, Suite] = {
    suite.name: suite
    for suite in (
        Suite(
            "pointmaze",
            "point mass on U, S, W, Pi: random- and hardest-task success",
            _POINT_MAZES,
            ("sac_her", "ve"),
            (0, 1, 2),
            {
                "sb3_ve/PointMaze-U-v0": 10_000,
                "sb3_ve/PointMaze-S-v0": 15_000,
                "sb3_ve/PointMaze-W-v0": 15_000,
                "sb3_ve/PointMaze-Pi-v0": 15_000,
            },
            ("success_random", "success_hardest"),
            eval_freq=5_000,
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=CPU_SCALE,
        ),
        Suite(
            "stitch-u",
            "constrained point-mass U (same-side training tasks): cross-side and hardest-task success",
            ("sb3_ve/PointMaze-U-Constrained-v0",),
            _ALL_METHODS,
            (0, 1, 2),
            {"sb3_ve/PointMaze-U-Constrained-v0": 15_000},
            ("success_cross_side", "success_hardest"),
            hyperparams=CPU_SCALE,
        ),
        Suite(
            "antmaze-u",
            "AntMaze U with full-state goals: random- and hardest-task success",
            ("sb3_ve/AntMaze-U-FullState-v0",),
            ("ve", "sac_her"),
            (0,),
            {"sb3_ve/AntMaze-U-FullState-v0": 100_000},
            ("success_random", "success_hardest"),
            eval_freq=25_000,
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=CPU_SCALE,
        ),
        Suite(
            "smoke",
            "tiny budget for tests: PointMaze U, 50-step episodes, tiny networks, 400 steps",
            ("sb3_ve/PointMaze-U-v0",),
            ("sac_her", "ve"),
            (0, 1),
            {"sb3_ve/PointMaze-U-v0": 400},
            ("success_random", "success_hardest"),
            eval_freq=200,
            eval_episodes={"random": 3, "hardest": 2, "cross_side": 3},
            hyperparams={
                "all": {
                    "env_kwargs": {"max_episode_steps": 50},
                    "batch_size": 32,
                    "learning_starts": 150,
                    "buffer_size": 5_000,
                    "policy_kwargs": {"net_arch": [32, 32]},
                },
                "vesac": {
                    "subgoal_net_arch": [32, 32],
                    "n_subgoal_samples": 2,
                    "replay_buffer_kwargs": {"n_candidates": 8, "density_batch_size": 64, "density_warmup_updates": 5},
                },
            },
        ),
    )
}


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

    @property
    def key(self) -> str:
        """Relative folder of the run in the suite directory: ``runs/<env>/<method>/seed_<seed>``."""
        return f"runs/{env_slug(self.env)}/{self.method}/seed_{self.seed}"


def env_slug(env_id: str) -> str:
    """Folder name of an env id (RL Zoo's: ``sb3_ve/PointMaze-U-v0`` -> ``sb3_ve-PointMaze-U-v0``)."""
    return env_id.replace("/", "-")


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """
    Hyperparameters ``base`` updated with ``overrides``; where both values are mappings, merged key by key.

    :param base: e.g. a hyperparameter file entry
    :param overrides: the values to set
    :return: a new dict (the inputs are left unchanged)
    """
    merged = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def load_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """
    The entry of an env in a shipped hyperparameter file.

    :param algo: ``vesac`` or ``sac``
    :param env_id: env id
    :raises ValueError: if the file or the entry does not exist
    """
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"sb3-ve ships no hyperparameter file for algo {algo!r} ({path}).")
    with open(path) as file:
        entries = yaml.safe_load(file)
    if env_id not in entries:
        raise ValueError(f"{path.name} has no entry for {env_id!r}; it has {sorted(entries)}.")
    return copy.deepcopy(entries[env_id])


def get_suite(name: str) -> Suite:
    """
    A suite by name.

    :raises ValueError: for an unknown name
    """
    if name not in SUITES:
        raise ValueError(f"Unknown suite {name!r}: expected one of {sorted(SUITES)}.")
    return SUITES[name]


def build_matrix(
    suite: Suite,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    timesteps: int | None = None,
) -> list[RunSpec]:
    """
    The runs of a suite (or of a selection of it).

    :param suite: the suite
    :param methods: method names (default: the suite's)
    :param envs: env ids (default: the suite's); others need entries in the methods' hyperparameter files
    :param seeds: seeds (default: the suite's)
    :param timesteps: training steps of every run (default: the suite's per-env budgets)
    :return: one :class:`RunSpec` per (env, method, seed)
    :raises ValueError: for unknown methods, envs without hyperparameters or a non-positive budget
    """
    import gymnasium as gym

    import sb3_ve  # noqa: F401  (registers the env ids)

    methods = tuple(methods or suite.methods)
    envs = tuple(envs or suite.envs)
    seeds = tuple(suite.seeds if seeds is None else seeds)
    unknown = [name for name in methods if name not in METHODS]
    if unknown:
        raise ValueError(f"Unknown method(s) {unknown}: expected some of {sorted(METHODS)}.")
    unregistered = [env for env in envs if env not in gym.registry]
    if unregistered:
        raise ValueError(f"Unknown env id(s) {unregistered}: register them (sb3-ve ids are registered by `import sb3_ve`).")
    if not seeds:
        raise ValueError("The matrix needs at least one seed.")
    if timesteps is not None and timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps}.")
    specs = []
    for env in envs:
        budget = timesteps if timesteps is not None else suite.timesteps.get(env)
        if budget is None:
            raise ValueError(f"Suite {suite.name!r} has no budget for {env!r}: pass --timesteps.")
        for name in methods:
            method = METHODS[name]
            hyperparams = load_hyperparams(method.algo, env)
            for scope in ("all", method.algo):
                hyperparams = merge(hyperparams, suite.hyperparams.get(scope, {}))
            hyperparams = merge(hyperparams, method.hyperparams)
            hyperparams["n_timesteps"] = int(budget)
            for seed in seeds:
                specs.append(
                    RunSpec(
                        suite.name,
                        name,
                        method.algo,
                        env,
                        int(seed),
                        int(budget),
                        hyperparams,
                        suite.eval_freqs.get(env, suite.eval_freq),
                        dict(suite.eval_episodes),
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
    return [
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


def execute_run(spec: RunSpec, run_folder: str | Path) -> dict[str, Any]:
    """
    Train one run in ``run_folder`` (emptied first) and read its final evaluation.

    Writes ``config.yml``, ``train.log``, RL Zoo's run directory under ``zoo/`` and ``run.json`` in it.
    Does not write ``result.json`` (the caller does, once the files are in place).

    :param spec: the run
    :param run_folder: its folder
    :return: the result: the spec's fields, ``run_dir`` (relative to ``run_folder``), ``final`` (last
        evaluation row), ``wall_time_s``, ``command``
    :raises RuntimeError: if training fails (the end of ``train.log`` is in the message)
    """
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
        "method": spec.method,
        "algo": spec.algo,
        "env": spec.env,
        "seed": spec.seed,
        "timesteps": spec.timesteps,
    }
    (run_dir / "run.json").write_text(json.dumps(info, indent=2))
    from sb3_ve.plot import read_evaluations

    evaluations = read_evaluations(run_dir)
    final = {key: float(values[-1]) for key, values in evaluations.items()}
    return {
        **info,
        "run_dir": str(run_dir.relative_to(run_folder)),
        "final": final,
        "wall_time_s": wall_time,
        "command": shlex.join(command),
    }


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


# ---------------------------------------------------------------------------------------------- matrix
def is_finished(suite_dir: Path, spec: RunSpec) -> bool:
    """Whether a run has its ``result.json`` (it is then never run again)."""
    return (suite_dir / spec.key / "result.json").is_file()


def _finish(suite_dir: Path, spec: RunSpec, result: dict[str, Any]) -> None:
    (suite_dir / spec.key / "result.json").write_text(json.dumps(result, indent=2))


def _report(done: int, total: int, result: dict[str, Any], metrics: Sequence[str]) -> None:
    scores = " ".join(f"{m}={result['final'][m]:.2f}" for m in metrics if m in result["final"])
    print(
        f"[{done}/{total}] {result['env']} {result['method']} seed {result['seed']}: {scores} ({result['wall_time_s']:.0f} s)",
        flush=True,
    )


def _run_local(specs: Sequence[RunSpec], suite_dir: Path, jobs: int, metrics: Sequence[str]) -> list[str]:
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
            _finish(suite_dir, spec, result)
            _report(done, len(specs), result, metrics)
    return failures


def _run_ray(specs: Sequence[RunSpec], suite_dir: Path, jobs: int, metrics: Sequence[str], address: str | None) -> list[str]:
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
        _finish(suite_dir, spec, result)
        _report(done, len(specs), result, metrics)
    return failures


def bootstrap_ci(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = N_BOOTSTRAP, seed: int = 0
) -> tuple[float, float]:
    """
    Percentile bootstrap interval of the mean.

    :param values: one value per seed
    :param confidence: coverage of the interval
    :param n_resamples: bootstrap resamples
    :param seed: seed of the resampling
    :return: (low, high); (v, v) for a single value
    """
    data = np.asarray(values, dtype=float)
    if data.size == 0:
        raise ValueError("bootstrap_ci needs at least one value.")
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(n_resamples, data.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha))


def aggregate(suite: Suite, results: Sequence[dict[str, Any]], metrics: Sequence[str] | None = None) -> dict[str, Any]:
    """
    Mean over seeds and 95 % bootstrap interval of each metric's final value, per env and method.

    :param suite: the suite
    :param results: the runs' results (``result.json`` contents)
    :param metrics: metrics to aggregate (default: the suite's)
    :return: ``{"suite", "metrics", "ci", "results": {env: {method: {metric: {"mean", "ci95", "n_seeds",
        "values", "seeds"}}}}}``
    """
    metrics = tuple(metrics or suite.metrics)
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for result in sorted(results, key=lambda r: (r["env"], r["method"], r["seed"])):
        table.setdefault(result["env"], {}).setdefault(result["method"], {"runs": []})["runs"].append(result)
    out: dict[str, Any] = {}
    for env, by_method in table.items():
        for method, entry in by_method.items():
            runs = entry["runs"]
            cell: dict[str, Any] = {"timesteps": sorted({run["timesteps"] for run in runs})}
            for metric in metrics:
                pairs = [(run["seed"], run["final"][metric]) for run in runs if metric in run["final"]]
                if not pairs:
                    continue
                values = [value for _, value in pairs]
                low, high = bootstrap_ci(values)
                cell[metric] = {
                    "mean": float(np.mean(values)),
                    "ci95": [low, high],
                    "n_seeds": len(values),
                    "values": values,
                    "seeds": [seed for seed, _ in pairs],
                }
            out.setdefault(env, {})[method] = cell
    return {
        "suite": suite.name,
        "metrics": list(metrics),
        "ci": f"95% percentile bootstrap of the mean over seeds ({N_BOOTSTRAP} resamples) of the final evaluation",
        "results": out,
    }


def versions() -> dict[str, Any]:
    """Python, platform, the relevant package versions and the git commit of the working tree."""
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
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "packages": found,
    }
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True).stdout
        info["git"] = {"commit": commit, "dirty": bool(dirty.strip())}
    except (OSError, subprocess.CalledProcessError):
        info["git"] = None
    return info


def _write_results_csv(path: Path, results: Sequence[dict[str, Any]]) -> None:
    finals = sorted({key for result in results for key in result["final"]} - {"timesteps"})  # the run's own column
    columns = ["env", "method", "seed", "timesteps", "wall_time_s", "run_dir", *finals]
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for result in sorted(results, key=lambda r: (r["env"], r["method"], r["seed"])):
            writer.writerow(
                {
                    **{key: result[key] for key in columns[:5]},
                    "run_dir": result["run_key"] + "/" + result["run_dir"],
                    **{key: value for key, value in result["final"].items() if key != "timesteps"},
                }
            )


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
) -> dict[str, Any]:
    """
    Run (or resume) a matrix and write its results, aggregate, plots and metadata.

    Finished runs (with a ``result.json``) are skipped; unfinished ones are deleted and rerun.

    :param suite: suite name or :class:`Suite`
    :param out: results root; the suite writes into ``<out>/<suite>/``
    :param jobs: runs in parallel (default: the number of cores); each run uses one torch thread
    :param methods: method names (default: the suite's)
    :param envs: env ids (default: the suite's)
    :param seeds: seeds (default: the suite's)
    :param timesteps: training steps of every run (default: the suite's budgets)
    :param backend: ``"local"`` (parallel local processes) or ``"ray"`` (one Ray task per run)
    :param ray_address: Ray cluster address (``"auto"``, ``"ray://host:10001"``); None with the ``ray``
        backend uses the running Ray instance, or starts a local one with ``jobs`` CPUs
    :param plots: write the learning-curve plots
    :return: the aggregate (also in ``aggregate.json``), with ``"launched"``: the runs run this time
    :raises RuntimeError: if runs failed (after the others finished; their results are kept)
    """
    suite = get_suite(suite) if isinstance(suite, str) else suite
    if backend not in BACKENDS:
        raise ValueError(f"Unknown backend {backend!r}: expected one of {BACKENDS}.")
    jobs = jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}.")
    specs = build_matrix(suite, methods, envs, seeds, timesteps)
    suite_dir = Path(out).resolve() / suite.name
    suite_dir.mkdir(parents=True, exist_ok=True)
    todo = [spec for spec in specs if not is_finished(suite_dir, spec)]
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    command = shlex.join(getattr(sys, "orig_argv", sys.argv))
    # A suite can be filled by several invocations (resumes, or env/seed subsets run side by side):
    # keep every one of them, with the runs it launched.
    history: list[dict[str, Any]] = []
    if (suite_dir / "meta.json").is_file():
        previous = json.loads((suite_dir / "meta.json").read_text())
        history = list(previous.get("invocations", []))
    history.append({"command": command, "started": started, "launched": [spec.key for spec in todo]})
    meta = {
        "command": command,
        "invocations": history,
        "started": started,
        "suite": asdict(suite),
        "selection": {"methods": methods, "envs": envs, "seeds": seeds, "timesteps": timesteps},
        "backend": backend,
        "jobs": jobs,
        "versions": versions(),
    }
    (suite_dir / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    print(
        f"Suite {suite.name}: {len(specs)} runs, {len(specs) - len(todo)} finished, "
        f"{len(todo)} to run ({backend}, {jobs} jobs)."
    )
    if backend == "local":
        failures = _run_local(todo, suite_dir, jobs, suite.metrics)
    else:
        failures = _run_ray(todo, suite_dir, jobs, suite.metrics, ray_address)
    results = []
    for spec in specs:
        if is_finished(suite_dir, spec):
            result = json.loads((suite_dir / spec.key / "result.json").read_text())
            results.append({**result, "run_key": spec.key})
    _write_results_csv(suite_dir / "results.csv", results)
    summary = aggregate(suite, results)
    summary["launched"] = len(todo)
    (suite_dir / "aggregate.json").write_text(json.dumps(summary, indent=2))
    if plots and results:
        from sb3_ve.plot import plot_learning_curves

        run_dirs = [suite_dir / result["run_key"] / result["run_dir"] for result in results]
        for metric in suite.metrics:
            plot_learning_curves(
                run_dirs,
                metric=metric,
                out=suite_dir / "plots" / f"{metric}.png",
                title=f"{suite.name}: {metric} (mean +- std over seeds)",
            )
    meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    meta["failures"] = failures
    (suite_dir / "meta.json").write_text(json.dumps(meta, indent=2, default=str))
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (rerun the same command to retry them):\n" + "\n".join(failures))
    return summary


# ---------------------------------------------------------------------------------------------- table
def format_cell(cell: Mapping[str, Any] | None, digits: int = 2, with_seeds: bool = False) -> str:
    """
    One aggregate cell as ``mean [low, high]`` (95 % bootstrap interval), or ``n/a``.

    :param cell: an ``aggregate.json`` cell with ``mean``, ``ci95`` and ``n_seeds``, or None
    :param digits: decimals
    :param with_seeds: append ``(n seeds)``
    :return: the text
    """
    if cell is None:
        return "n/a"
    low, high = cell["ci95"]
    text = f"{cell['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
    return f"{text} ({cell.get('n_seeds', '?')} seeds)" if with_seeds else text


def format_table(aggregates: Sequence[Mapping[str, Any]], digits: int = 2) -> str:
    """
    Markdown tables of aggregates: per suite, a row per env and metric, a column per method,
    cells ``mean [low, high]`` (95 % bootstrap interval over seeds).

    :param aggregates: contents of ``aggregate.json`` files
    :param digits: decimals
    :return: Markdown text
    """
    lines: list[str] = []
    for summary in aggregates:
        results = summary["results"]
        methods = sorted({method for by_method in results.values() for method in by_method})
        seeds = sorted(
            {cell[m]["n_seeds"] for by in results.values() for cell in by.values() for m in summary["metrics"] if m in cell}
        )
        steps = sorted({t for by in results.values() for cell in by.values() for t in cell.get("timesteps", [])})
        lines += [
            f"### {summary['suite']}",
            "",
            f"Final evaluation after {', '.join(f'{t:,}' for t in steps)} env steps; mean over "
            f"{'/'.join(map(str, seeds))} seeds [95% bootstrap interval].",
            "",
            "| env | metric | " + " | ".join(methods) + " |",
            "|---|---|" + "---|" * len(methods),
        ]
        for env in sorted(results):
            for metric in summary["metrics"]:
                cells = []
                for method in methods:
                    cells.append(format_cell(results[env].get(method, {}).get(metric), digits))
                lines.append(f"| {env.removeprefix('sb3_ve/')} | {metric} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


#: markers of the generated results section of a Markdown file (``--update-readme``)
RESULTS_BEGIN, RESULTS_END = "<!-- benchmark-results:begin -->", "<!-- benchmark-results:end -->"


def update_marked_section(path: str | Path, text: str) -> None:
    """
    Replace the text between :data:`RESULTS_BEGIN` and :data:`RESULTS_END` in a Markdown file.

    :param path: the file (e.g. ``README.md``)
    :param text: the new content of the section
    :raises ValueError: if the file does not hold both markers, in this order, once
    """
    path = Path(path)
    content = path.read_text()
    if (
        content.count(RESULTS_BEGIN) != 1
        or content.count(RESULTS_END) != 1
        or content.index(RESULTS_BEGIN) > content.index(RESULTS_END)
    ):
        raise ValueError(
            f"{path} must contain the lines {RESULTS_BEGIN!r} and {RESULTS_END!r} once each, in this order: the "
            "generated table replaces what is between them."
        )
    head, rest = content.split(RESULTS_BEGIN)
    _, tail = rest.split(RESULTS_END)
    path.write_text(f"{head}{RESULTS_BEGIN}\n{text.strip()}\n{RESULTS_END}{tail}")


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of ``python -m sb3_ve.benchmark``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_ve.benchmark", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--suite", choices=sorted(SUITES), help="run (or resume) this suite")
    action.add_argument(
        "--table",
        nargs="*",
        metavar="AGGREGATE_JSON",
        help="print a Markdown table of these aggregate.json files (default: all under --out)",
    )
    action.add_argument("--list", action="store_true", help="list the suites and methods")
    parser.add_argument("--out", default=DEFAULT_OUT, help=f"results root (default: {DEFAULT_OUT})")
    parser.add_argument("--jobs", type=int, default=None, help="parallel runs (default: number of cores)")
    parser.add_argument("--methods", nargs="+", default=None, help=f"subset of methods ({', '.join(METHODS)})")
    parser.add_argument("--envs", nargs="+", default=None, help="subset of env ids")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="seeds (default: the suite's)")
    parser.add_argument("--timesteps", type=int, default=None, help="training steps of every run (default: the suite's)")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes (default) or Ray tasks")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the plots")
    parser.add_argument("--table-out", default=None, help="also write the --table output to this file")
    parser.add_argument(
        "--update-readme",
        default=None,
        metavar="FILE",
        help=f"also replace the section between {RESULTS_BEGIN} and {RESULTS_END} of FILE with the --table output",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """
    Entry point of ``python -m sb3_ve.benchmark``.

    :param argv: command line without the program name (default: ``sys.argv[1:]``)
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        for suite in SUITES.values():
            budgets = ", ".join(f"{env.removeprefix('sb3_ve/')} {n:,}" for env, n in suite.timesteps.items())
            print(
                f"{suite.name}: {suite.description}\n"
                f"  methods {', '.join(suite.methods)}; seeds {suite.seeds}; steps {budgets}"
            )
        for method in METHODS.values():
            print(f"method {method.name} ({method.algo}): {method.description}")
        return
    if args.table is not None:
        files = [Path(p) for p in args.table] or sorted(Path(args.out).glob("*/aggregate.json"))
        if not files:
            parser.error(f"no aggregate.json under {args.out}")
        text = format_table([json.loads(Path(p).read_text()) for p in files])
        print(text)
        if args.table_out:
            Path(args.table_out).write_text(text)
        if args.update_readme:
            update_marked_section(args.update_readme, text)
        return
    try:
        run_suite(
            args.suite,
            out=args.out,
            jobs=args.jobs,
            methods=args.methods,
            envs=args.envs,
            seeds=args.seeds,
            timesteps=args.timesteps,
            backend=args.backend,
            ray_address=args.ray_address,
            plots=not args.no_plots,
        )
    except (ValueError, RuntimeError) as error:
        parser.exit(1, f"{parser.prog}: error: {error}\n")


if __name__ == "__main__":
    main()
