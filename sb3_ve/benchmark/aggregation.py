"""
The aggregate of a suite's runs (``aggregate.json``): per env, method and metric the final values over seeds,
the time to solve with its ratios, and the evaluations at given steps. The statistics are those of
:mod:`sb3_ve.benchmark.metrics`.

Final values: per env, method and metric the mean over seeds of each run's last evaluation, with a
95 % percentile-bootstrap interval of the mean (:func:`~sb3_ve.benchmark.metrics.bootstrap_ci`). A run
stopped early by its suite's :class:`~sb3_ve.benchmark.suites.StopRule` counts with its last evaluation.

Time to solve: for each ``success_*`` metric and threshold of the suite (0.5, 0.8), each run's
:func:`~sb3_ve.benchmark.metrics.time_to_solve`, in env steps and in training seconds without evaluation,
and over seeds their :func:`~sb3_ve.benchmark.metrics.censored_median` (runs that never reach the threshold
are censored at their last evaluation; rule in :mod:`sb3_ve.benchmark.metrics`). Ratios of the suite's
(method, baseline) pairs: :func:`time_to_solve_ratio`, the
:func:`~sb3_ve.benchmark.metrics.ratio_of_medians` of the two cells.

Evaluations at given steps (:func:`at_steps`, for suites with
:attr:`~sb3_ve.benchmark.suites.Suite.report_steps`): each metric's mean over the seeds that have an
evaluation at exactly that step, with the same bootstrap interval as the final values, and the training
wall-clock per env step up to it. A run stopped early before a step has no value there; the cell says how
many seeds it holds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_ve.benchmark.metrics import N_BOOTSTRAP, bootstrap_ci, censored_median, ratio_of_medians, time_to_solve
from sb3_ve.benchmark.suites import Suite

#: the units of the time to solve: env steps and the training wall-clock without evaluation
TIME_UNITS = ("steps", "train_time_s")

CI_RULE = f"95% percentile bootstrap of the mean over seeds ({N_BOOTSTRAP} resamples) of the final evaluation"
TIME_TO_SOLVE_RULE = (
    "env steps and training wall-clock seconds without evaluation (train_time_s) until a run's success first reaches "
    "the threshold; runs that never do are censored at their last evaluation and rank after every run that does; "
    "median over seeds ('> budget' when its rank falls on a censored run: more than half the seeds for an odd count, "
    f"at least half for an even one) with a conservative 95% percentile-bootstrap interval ({N_BOOTSTRAP} resamples)"
)
#: evaluation columns of the "at steps" table besides the suite's metrics: the planner's subgoal error and its
#: straight-line-midpoint baseline on the same states (:class:`~sb3_ve.callbacks.GoalEvalCallback`)
AT_STEPS_EXTRA = ("subgoal_mse", "subgoal_mse_midpoint")
AT_STEPS_RULE = (
    f"mean over the seeds with an evaluation at exactly that step, 95% percentile bootstrap ({N_BOOTSTRAP} resamples); "
    "train_ms_per_step: 1000 * train_time_s / env steps at that evaluation (training wall-clock without evaluation, "
    "env steps and gradient steps together)"
)


# ---------------------------------------------------------------------------------------------- at given steps
def _mean_cell(pairs: Sequence[tuple[int, float]]) -> dict[str, Any]:
    values = [value for _, value in pairs]
    low, high = bootstrap_ci(values)
    return {
        "mean": float(np.mean(values)),
        "ci95": [low, high],
        "n_seeds": len(values),
        "values": values,
        "seeds": [seed for seed, _ in pairs],
    }


def at_steps(runs: Sequence[Mapping[str, Any]], metrics: Sequence[str], steps: Sequence[int]) -> dict[str, Any]:
    """
    One cell's evaluations at given env steps, over its seeds (the rule is :data:`AT_STEPS_RULE`).

    :param runs: the cell's runs, each with ``seed`` and ``evaluations`` (``evaluations.csv`` as column -> values)
    :param metrics: evaluation columns to average (columns a run lacks are skipped for it)
    :param steps: env steps; a run counts at a step only if it has an evaluation at exactly that step
    :return: ``{step (str): {metric: {"mean", "ci95", "n_seeds", "values", "seeds"}, "train_ms_per_step": ...,
        "n_runs": runs of the cell}}``; a step no run evaluated at is left out
    """
    out: dict[str, Any] = {}
    for step in steps:
        rows = []
        for run in runs:
            evaluations = run.get("evaluations") or {}
            timesteps = [float(t) for t in evaluations.get("timesteps", [])]
            if float(step) in timesteps:
                rows.append((run["seed"], evaluations, timesteps.index(float(step))))
        if not rows:
            continue
        cell: dict[str, Any] = {"n_runs": len(runs)}
        for metric in (*metrics, "train_ms_per_step"):
            column = "train_time_s" if metric == "train_ms_per_step" else metric
            pairs = []
            for seed, evaluations, index in rows:
                if column not in evaluations or len(evaluations[column]) <= index:
                    continue
                value = float(evaluations[column][index])
                if not math.isfinite(value):
                    continue
                pairs.append((seed, 1000.0 * value / step if metric == "train_ms_per_step" else value))
            if pairs:
                cell[metric] = _mean_cell(pairs)
        out[str(step)] = cell
    return out


# ---------------------------------------------------------------------------------------------- aggregate
def _stopped(result: Mapping[str, Any]) -> Mapping[str, Any] | None:
    return result.get("stopped_early") or None


def _time_cells(runs: Sequence[Mapping[str, Any]], metric: str, thresholds: Sequence[float]) -> dict[str, Any]:
    cells: dict[str, Any] = {}
    for threshold in thresholds:
        per_seed = []
        for run in runs:
            evaluations = run.get("evaluations")
            if evaluations is None or metric not in evaluations:
                continue
            per_seed.append({"seed": run["seed"], **time_to_solve(evaluations, metric, threshold)})
        if not per_seed:
            continue
        cell: dict[str, Any] = {"per_seed": per_seed}
        for unit in TIME_UNITS:
            bound_key = "censored_at_steps" if unit == "steps" else "censored_at_s"
            if any(row[bound_key] is None for row in per_seed):
                continue  # no train_time_s column (runs made before it existed)
            cell[unit] = censored_median([row[unit] for row in per_seed], [row[bound_key] for row in per_seed])
        cells[f"{threshold:g}"] = cell
    return cells


def time_to_solve_ratio(
    summary: Mapping[str, Any], env: str, metric: str, threshold: float, method: str, baseline: str, unit: str = "steps"
) -> dict[str, Any] | None:
    """
    Ratio of two methods' median time to solve, from an aggregate (:func:`ratio_of_medians`).

    :param summary: an aggregate (``aggregate.json``) with ``time_to_solve``
    :param env: env id
    :param metric: success metric, e.g. ``success_hardest``
    :param threshold: the threshold (0.5, 0.8)
    :param method: the method (numerator), e.g. ``ve``
    :param baseline: the baseline (denominator), e.g. ``sac_her``
    :param unit: ``steps`` or ``train_time_s``
    :return: the ratio, or None if either method has no time to solve there
    """
    if unit not in TIME_UNITS:
        raise ValueError(f"Unknown unit {unit!r}: expected one of {TIME_UNITS}.")
    by_method = summary.get("time_to_solve", {}).get("results", {}).get(env, {})
    cells = [by_method.get(name, {}).get(metric, {}).get(f"{threshold:g}") for name in (method, baseline)]
    if any(cell is None or unit not in cell for cell in cells):
        return None
    bound_key = "censored_at_steps" if unit == "steps" else "censored_at_s"
    (a, b) = ([row[unit] for row in cell["per_seed"]] for cell in cells)  # type: ignore[index]
    (ca, cb) = ([row[bound_key] for row in cell["per_seed"]] for cell in cells)  # type: ignore[index]
    return ratio_of_medians(a, b, ca, cb)


def aggregate(suite: Suite, results: Sequence[Mapping[str, Any]], metrics: Sequence[str] | None = None) -> dict[str, Any]:
    """
    Per env and method: the mean over seeds of each metric's final value with its 95 % bootstrap
    interval, the runs stopped early, and (for runs with their ``evaluations``) the time to solve and,
    for suites with ``report_steps``, the evaluations at those steps (:func:`at_steps`).

    :param suite: the suite
    :param results: the runs' results (``result.json`` contents; with ``"evaluations"``, the run's
        ``evaluations.csv`` as column -> values, for the time to solve)
    :param metrics: metrics to aggregate (default: the suite's)
    :return: ``{"suite", "suite_version", "metrics", "ci", "results": {env: {method: {"timesteps",
        "stopped_early", metric: {"mean", "ci95", "n_seeds", "values", "seeds"}}}}, "time_to_solve":
        {"thresholds", "rule", "results": {env: {method: {metric: {threshold: {"per_seed", "steps",
        "train_time_s"}}}}}, "ratios": [...], "at_steps" (suites with ``report_steps``): {"steps", "rule",
        "results": {env: {method: :func:`at_steps`}}}}``
    """
    metrics = tuple(metrics or suite.metrics)
    table: dict[str, dict[str, list[Mapping[str, Any]]]] = {}
    for result in sorted(results, key=lambda r: (r["env"], r["method"], r["seed"])):
        table.setdefault(result["env"], {}).setdefault(result["method"], []).append(result)
    out: dict[str, Any] = {}
    times: dict[str, Any] = {}
    steps: dict[str, Any] = {}
    success_metrics = [metric for metric in metrics if metric.startswith("success_")]
    for env, by_method in table.items():
        for method, runs in by_method.items():
            cell: dict[str, Any] = {"timesteps": sorted({run["timesteps"] for run in runs})}
            stopped = [(run["seed"], _stopped(run)) for run in runs if _stopped(run)]
            if stopped:
                cell["stopped_early"] = {
                    "seeds": [seed for seed, _ in stopped],
                    "timesteps": [info["timesteps"] for _, info in stopped],  # type: ignore[index]
                    "n_seeds": len(runs),
                }
            for metric in metrics:
                pairs = [(run["seed"], run["final"][metric]) for run in runs if metric in run["final"]]
                if not pairs:
                    continue
                cell[metric] = _mean_cell(pairs)
            out.setdefault(env, {})[method] = cell
            for metric in success_metrics:
                cells = _time_cells(runs, metric, suite.solve_thresholds)
                if cells:
                    times.setdefault(env, {}).setdefault(method, {})[metric] = cells
            if suite.report_steps:
                cells = at_steps(runs, (*metrics, *AT_STEPS_EXTRA), suite.report_steps)
                if cells:
                    steps.setdefault(env, {})[method] = cells
    summary: dict[str, Any] = {
        "suite": suite.name,
        "suite_version": suite.version,
        "metrics": list(metrics),
        "ci": CI_RULE,
        "results": out,
    }
    if times:
        summary["time_to_solve"] = {"thresholds": list(suite.solve_thresholds), "rule": TIME_TO_SOLVE_RULE, "results": times}
        ratios = []
        for method, baseline in suite.ratios:
            for env in sorted(times):
                for metric in success_metrics:
                    for threshold in suite.solve_thresholds:
                        for unit in TIME_UNITS:
                            ratio = time_to_solve_ratio(summary, env, metric, threshold, method, baseline, unit)
                            if ratio is not None:
                                ratios.append(
                                    {
                                        "env": env,
                                        "metric": metric,
                                        "threshold": threshold,
                                        "unit": unit,
                                        "method": method,
                                        "baseline": baseline,
                                        **ratio,
                                    }
                                )
        summary["ratios"] = ratios
    if steps:
        summary["at_steps"] = {"steps": list(suite.report_steps), "rule": AT_STEPS_RULE, "results": steps}
    return summary
