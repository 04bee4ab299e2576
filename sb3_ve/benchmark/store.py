"""
The run store: the folders that hold a suite's runs and what is read from and written to them.

Folders:

* experiments go to ``--out`` (default :data:`DEFAULT_OUT`, ``logs/benchmarks/``, ignored by git);
* the committed evidence lives in :data:`RESULTS_DIR` (``benchmarks/results/<suite>/``). Only
  ``save_results=True`` (``--save-results``) writes there, and only the suite's own matrix at its own
  budgets (subsets of its envs, methods and seeds fill part of it); the ``smoke`` suite, another
  ``timesteps``, or methods and seeds the suite does not have are refused. Any other run whose
  folder is under ``benchmarks/results/`` or holds files tracked by git is refused too
  (:func:`suite_folder`);
* superseded suite versions are kept in ``benchmarks/results/archive/<suite>-v<version>/``
  (:data:`ARCHIVE`); a folder that holds another version of the suite is refused until it is archived.

A run is finished when its ``result.json`` exists. A finished run is never run again; it must have
been made with the same settings as the matrix asks for now (the same
:class:`~sb3_ve.benchmark.matrix.RunSpec`), else :func:`check_finished_run` stops with an error instead of
mixing settings. Each run's small files are committed with the suite (``.gitignore`` keeps out the
models, replay buffers, tensorboard event files and RL Zoo's per-episode files), so on a fresh clone the
committed runs count as finished, and :func:`write_derived` regenerates ``results.csv``,
``aggregate.json`` and the plots from those small files alone (:func:`read_results`).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sb3_ve.benchmark.aggregation import aggregate
from sb3_ve.benchmark.matrix import RunSpec
from sb3_ve.benchmark.suites import Suite
from sb3_ve.callbacks import EVALUATIONS_FILE, read_evaluations

#: default folder of experiments (ignored by git): ``logs/benchmarks/<suite>/``
DEFAULT_OUT = os.path.join("logs", "benchmarks")
#: folder of the committed results (relative to the working directory, the repository root)
RESULTS_DIR = os.path.join("benchmarks", "results")
#: sub-folder of :data:`RESULTS_DIR` with superseded suite versions: ``archive/<suite>-v<version>/``
ARCHIVE = "archive"
#: files of a run folder that mark it finished / hold its result
RESULT_FILE = "result.json"
#: the folder above the package: the repository when it was imported from a checkout (see :func:`repository`)
REPO = Path(__file__).resolve().parents[2]


def find_results_dir(results_dir: str | Path = RESULTS_DIR) -> Path:
    """
    The folder of the committed results to read from: ``results_dir`` where it exists; for the default
    :data:`RESULTS_DIR` (relative to the repository root) from another working directory, the one of the
    repository this package was imported from, when that is a checkout (:data:`REPO`).

    :param results_dir: ``--results-dir``
    :return: the folder
    :raises FileNotFoundError: naming the folders looked in and how to point at the results
    """
    given = Path(results_dir)
    candidates = [given]
    if not given.is_absolute() and given == Path(RESULTS_DIR):
        candidates.append(REPO / RESULTS_DIR)
    for folder in candidates:
        if folder.is_dir():
            return folder
    looked = ", ".join(str(folder.resolve()) for folder in candidates)
    raise FileNotFoundError(
        f"No committed results folder found (looked in {looked}): run from the root of an sb3-ve checkout, pass "
        "--results-dir <checkout>/benchmarks/results, or pass the aggregate.json files themselves."
    )


def _committed_roots() -> list[Path]:
    roots = {Path(RESULTS_DIR).resolve()}
    if (REPO / RESULTS_DIR).is_dir():
        roots.add((REPO / RESULTS_DIR).resolve())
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
    require_suite_version(suite, suite_dir, results_dir)
    return suite_dir


def require_suite_version(suite: Suite, suite_dir: Path, results_dir: str | Path) -> None:
    """
    Refuse a folder that holds results of another version of the suite (they must be archived first).

    :param suite: the suite
    :param suite_dir: its folder
    :param results_dir: root of the committed results (for the ``git mv`` into :data:`ARCHIVE` that the error names)
    :raises ValueError: for a folder of another suite version
    """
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


def write_derived(suite: Suite, suite_dir: Path, plots: bool) -> dict[str, Any]:
    """
    Write ``results.csv``, ``aggregate.json`` and (``plots``) the plots of a suite folder from every finished run in it.

    :param suite: the suite
    :param suite_dir: its folder
    :param plots: write the plots (``plots/<metric>.png``)
    :return: the aggregate, with ``"runs"``: the results it was made from
    :raises ValueError: for runs of another suite version
    """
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
