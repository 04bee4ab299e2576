"""
Executing a suite: one run (a ``python -m sb3_ve.train`` process, :func:`execute_run`), the matrix on local
processes or Ray tasks with resuming (:func:`run_suite`), and regenerating a folder's derived files from its
finished runs (:func:`rebuild_suite`).

Each run is a separate process (one torch thread) with RL Zoo's loop, the run's complete hyperparameter entry
(``config.yml``) and the goal evaluation (:class:`~sb3_ve.callbacks.GoalEvalCallback`). ``result.json`` is
written last, once the run's files are in place: a run with one is finished, an unfinished one is deleted and
rerun.

Ray (``backend="ray"``, ``pip install "sb3-ve[ray]"``): each run is a Ray task of one CPU that trains in a
temporary folder of its worker and returns the folder as an archive, which the driver unpacks into the same
layout; so no shared file system is needed, but every node needs sb3-ve and its dependencies installed (the same
versions).
"""

from __future__ import annotations

import io
import json
import os
import shlex
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sb3_ve.benchmark.matrix import RunSpec, build_matrix
from sb3_ve.benchmark.provenance import (
    command_line,
    machine_info,
    merge_invocations,
    now,
    read_meta,
    run_provenance,
    versions,
    write_meta,
)
from sb3_ve.benchmark.store import (
    DEFAULT_OUT,
    RESULT_FILE,
    RESULTS_DIR,
    check_finished_run,
    suite_folder,
    write_derived,
)
from sb3_ve.benchmark.suites import Suite, env_slug, get_suite
from sb3_ve.callbacks import EARLY_STOP_FILE, EVALUATIONS_FILE, read_evaluations
from sb3_ve.utils import extra_install_hint

BACKENDS = ("local", "ray")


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
    with extra_install_hint("sb3_ve.benchmark"):
        import yaml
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


def _finish(suite_dir: Path, spec: RunSpec, result: dict[str, Any], provenance: Mapping[str, Any]) -> None:
    (suite_dir / spec.key / RESULT_FILE).write_text(json.dumps({**result, **provenance, "finished": now()}, indent=2))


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
    with extra_install_hint("python -m sb3_ve.benchmark --backend ray", extra="ray"):
        import ray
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
    command = command_line()
    info = versions()
    provenance = {"benchmark_command": command, "git": info["git"]}
    meta = read_meta(suite_dir)
    # A suite can be filled by several invocations (resumes, or env/seed subsets run side by side):
    # keep every one of them, with the commit and the runs it launched.
    history = list(meta.get("invocations", []))
    history.append({"command": command, "started": now(), "commit": info["git"], "launched": [spec.key for spec in todo]})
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
    write_meta(suite_dir, meta)
    print(
        f"Suite {suite.name}: {len(specs)} runs, {len(specs) - len(todo)} finished, "
        f"{len(todo)} to run ({backend}, {jobs} jobs) in {suite_dir}."
    )
    if backend == "local":
        failures = _run_local(todo, suite_dir, jobs, suite.metrics, provenance)
    else:
        failures = _run_ray(todo, suite_dir, jobs, suite.metrics, ray_address, provenance)
    summary = write_derived(suite, suite_dir, plots)
    meta["runs"] = run_provenance(summary.pop("runs"))
    meta["finished"] = now()
    meta["failures"] = failures
    history[-1]["finished"] = meta["finished"]
    # invocations side by side (subsets of one suite) each rewrite meta.json: keep those written meanwhile
    meta["invocations"] = merge_invocations(history, read_meta(suite_dir).get("invocations", []))
    write_meta(suite_dir, meta)
    summary["launched"] = len(todo)
    if save_results and todo:
        print(f"Commit the new runs' small files with the suite: git add {suite_dir} (.gitignore keeps the heavy files out).")
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (rerun the same command to retry them):\n" + "\n".join(failures))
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
    meta = read_meta(suite_dir)
    summary = write_derived(suite, suite_dir, plots)
    meta.setdefault("invocations", []).append(
        {"command": command_line(), "started": now(), "action": "rebuild", "launched": []}
    )
    meta.update(
        {
            "suite_version": suite.version,
            "suite": asdict(suite),
            "runs": run_provenance(summary["runs"]),
            "rebuilt": now(),
        }
    )
    write_meta(suite_dir, meta)
    return summary
