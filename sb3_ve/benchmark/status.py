"""
Status of a suite folder: which runs of the suite's matrix it holds, cell by cell, and the cost of the
missing ones estimated from the finished ones (:func:`suite_status`, ``--status``); nothing is run or written.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any

from sb3_ve.benchmark.matrix import RunSpec, build_matrix
from sb3_ve.benchmark.store import DEFAULT_OUT, RESULT_FILE, RESULTS_DIR, check_finished_run, require_suite_version
from sb3_ve.benchmark.suites import Suite, get_suite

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
    require_suite_version(suite, suite_dir, root)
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


def is_finished(suite_dir: Path, spec: RunSpec) -> bool:
    """
    Whether a run has its ``result.json`` (it is then never run again).

    :param suite_dir: the suite folder
    :param spec: the run
    """
    return (suite_dir / spec.key / RESULT_FILE).is_file()
