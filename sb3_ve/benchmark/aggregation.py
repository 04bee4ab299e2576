"""
Metrics over seeds: final values, time to solve with censoring, ratios, evaluations at given steps.

Final values: per env, method and metric the mean over seeds of each run's last evaluation, with a
95 % percentile-bootstrap interval of the mean (:func:`bootstrap_ci`). A run stopped early by its
suite's :class:`~sb3_ve.benchmark.suites.StopRule` counts with its last evaluation.

Time to solve (:func:`time_to_solve`): for each ``success_*`` metric and threshold (0.5, 0.8), the
env steps, and the training wall-clock without evaluation (``train_time_s`` of
:class:`~sb3_ve.callbacks.GoalEvalCallback`), at the first evaluation whose success is
``>= threshold``. A run that never gets there is **censored** at its last evaluation (its budget,
or where it stopped early): it is recorded as "not reached by ``censored_at``", never as a number.

Over seeds (:func:`censored_median`), censored runs rank after every run that reached the threshold
(their time is "more than the budget"; the budget is the same for every run of a cell):

* the median is the usual one of the ranked values (the middle one; for an even count the mean of
  the two middle ones). It is **not reached** ("> budget") when the middle rank falls on a
  censored run: with an odd count when more than half the seeds are censored, with an even count
  when at least half are; it is then reported by its lower bound, the smallest censoring point of
  the censored seeds ("> 40k");
* its 95 % interval is a percentile bootstrap of the median over seeds (10,000 resamples, seeded),
  taken conservatively (the lower end rounds down, the upper end up to an attained resample
  value); an end that falls on a censored resample is "> budget". With 3-5 seeds the bootstrap
  median can only take the seeds' own values, so the interval is close to [min, max] of the seeds
  and its coverage is below the nominal 95 %: read it as the spread over seeds.

Ratios (:func:`ratio_of_medians`, e.g. VE / SAC + HER): the ratio of the two medians, with a
percentile-bootstrap interval over independent resamples of each method's seeds. If the method's
median is not reached the ratio is reported as "> bound / baseline"; if the baseline's is not
reached, "< method / bound"; if neither, it is undefined. A censored seed's time is only known to
exceed its censoring point, so each end of the interval takes it at the extreme that widens it: the
lower end from resamples in which the method's censored seeds sit at their censoring points and the
baseline's at +inf, the upper end from resamples in which the method's sit at +inf and the
baseline's at their censoring points (without censoring points: +inf for both ends, and an
undefined inf / inf as 0 for the lower end and +inf for the upper). The interval is widened, never
narrowed: a censored baseline bounds the upper end by method / censoring point instead of
collapsing it to 0.

Evaluations at given steps (:func:`at_steps`, for suites with
:attr:`~sb3_ve.benchmark.suites.Suite.report_steps`, e.g. the planner ablation of issue 11 at 10k
and 20k): each metric's mean over the seeds that have an evaluation at exactly that step, with the
same bootstrap interval as the final values, and the training wall-clock per env step up to it.
A run stopped early before a step has no value there; the cell says how many seeds it holds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_ve.benchmark.suites import Suite

#: bootstrap resamples of the confidence intervals
N_BOOTSTRAP = 10_000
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
#: straight-line-midpoint baseline on the same states (:class:`~sb3_ve.callbacks.GoalEvalCallback`, issue 11)
AT_STEPS_EXTRA = ("subgoal_mse", "subgoal_mse_midpoint")
AT_STEPS_RULE = (
    f"mean over the seeds with an evaluation at exactly that step, 95% percentile bootstrap ({N_BOOTSTRAP} resamples); "
    "train_ms_per_step: 1000 * train_time_s / env steps at that evaluation (training wall-clock without evaluation, "
    "env steps and gradient steps together)"
)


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


# ---------------------------------------------------------------------------------------------- time to solve
def time_to_solve(evaluations: Mapping[str, Sequence[float]], metric: str, threshold: float) -> dict[str, Any]:
    """
    Env steps and training wall-clock of one run until ``metric`` first reaches ``threshold``.

    :param evaluations: the run's ``evaluations.csv`` as column -> values (:func:`sb3_ve.callbacks.read_evaluations`)
    :param metric: a success column, e.g. ``success_hardest``
    :param threshold: the success rate to reach (``>=``)
    :return: ``{"reached": bool, "steps": float | None, "train_time_s": float | None,
        "censored_at_steps": float, "censored_at_s": float | None}``: the step and the wall-clock
        (None where ``evaluations.csv`` has no ``train_time_s`` column) of the first evaluation with
        ``metric >= threshold``; for a run that never reaches it ``steps`` and ``train_time_s`` are
        None and it is censored at its last evaluation (``censored_at_*``)
    :raises KeyError: if the metric was not measured
    """
    if metric not in evaluations:
        raise KeyError(f"{metric!r} is not a column of the evaluations (columns: {sorted(evaluations)}).")
    steps = np.asarray(evaluations["timesteps"], dtype=float)
    values = np.asarray(evaluations[metric], dtype=float)
    clock = np.asarray(evaluations["train_time_s"], dtype=float) if "train_time_s" in evaluations else None
    reached = np.flatnonzero(values >= threshold)
    last_clock = None if clock is None else float(clock[-1])
    out: dict[str, Any] = {"censored_at_steps": float(steps[-1]), "censored_at_s": last_clock}
    if reached.size == 0:
        return {"reached": False, "steps": None, "train_time_s": None, **out}
    first = int(reached[0])
    return {
        "reached": True,
        "steps": float(steps[first]),
        "train_time_s": None if clock is None else float(clock[first]),
        **out,
    }


def _ranked(values: Sequence[float | None]) -> np.ndarray:
    """Values with "not reached" (None) as +inf: a censored run ranks after every run that reached."""
    return np.array([math.inf if value is None else float(value) for value in values], dtype=float)


def _at_censoring_points(ranked: np.ndarray, censored_at: Sequence[float | None] | None) -> np.ndarray:
    """Ranked values with each censored seed (+inf) at its censoring point where one is given (else +inf)."""
    if censored_at is None:
        return ranked
    if len(censored_at) != ranked.size:
        raise ValueError(f"Got {len(censored_at)} censoring points for {ranked.size} seeds: give one per seed.")
    points = np.array([math.inf if point is None else float(point) for point in censored_at], dtype=float)
    return np.where(np.isinf(ranked), points, ranked)


def _median(data: np.ndarray, axis: int = -1) -> np.ndarray:
    # the usual median; +inf propagates (inf + x = inf, no inf - inf occurs)
    return np.median(data, axis=axis)


def censored_median(
    values: Sequence[float | None],
    censored_at: Sequence[float] | None = None,
    confidence: float = 0.95,
    n_resamples: int = N_BOOTSTRAP,
    seed: int = 0,
) -> dict[str, Any]:
    """
    Median over seeds of a right-censored time with its bootstrap interval (rule in the module docstring).

    :param values: one value per seed; None for a seed that did not reach the threshold (censored)
    :param censored_at: each seed's censoring point (its budget); used for the lower bound of a
        median that is not reached
    :param confidence: coverage of the interval
    :param n_resamples: bootstrap resamples
    :param seed: seed of the resampling
    :return: ``{"median": float | None, "bound": float | None, "ci95": [low, high], "n_seeds",
        "n_reached"}``: ``median`` None means not reached, with ``bound`` its lower bound; an interval
        end None means "beyond the budget"
    :raises ValueError: for no value
    """
    data = _ranked(values)
    if data.size == 0:
        raise ValueError("censored_median needs at least one value.")
    median = float(_median(data))
    rng = np.random.default_rng(seed)
    medians = _median(data[rng.integers(0, data.size, size=(n_resamples, data.size))], axis=1)
    alpha = (1.0 - confidence) / 2.0
    low = float(np.quantile(medians, alpha, method="lower"))
    high = float(np.quantile(medians, 1.0 - alpha, method="higher"))
    bound = None
    if math.isinf(median):
        points = [c for c, v in zip(censored_at or [], values, strict=False) if v is None and c is not None]
        bound = float(min(points)) if points else None
    return {
        "median": None if math.isinf(median) else median,
        "bound": bound,
        "ci95": [None if math.isinf(low) else low, None if math.isinf(high) else high],
        "n_seeds": int(data.size),
        "n_reached": int(np.isfinite(data).sum()),
    }


def ratio_of_medians(
    values: Sequence[float | None],
    baseline: Sequence[float | None],
    censored_at: Sequence[float] | None = None,
    baseline_censored_at: Sequence[float] | None = None,
    confidence: float = 0.95,
    n_resamples: int = N_BOOTSTRAP,
    seed: int = 0,
) -> dict[str, Any]:
    """
    Ratio of two censored medians (a method's time to solve over a baseline's) with its bootstrap interval.

    Rule in the module docstring. Below 1: the method needs less than the baseline.

    :param values: the method's time to solve per seed (None: not reached)
    :param baseline: the baseline's time to solve per seed (None: not reached)
    :param censored_at: the method's censoring points (budgets) per seed
    :param baseline_censored_at: the baseline's censoring points per seed
    :param confidence: coverage of the interval
    :param n_resamples: bootstrap resamples (each method's seeds resampled independently)
    :param seed: seed of the resampling
    :return: ``{"ratio": float | None, "relation": "=" | ">" | "<" | None, "ci95": [low, high], "n_seeds":
        [method's, baseline's]}``: ``relation`` ``">"`` (``"<"``) makes ``ratio`` a lower (upper) bound, None means
        undefined (neither median reached); an interval end of None is +inf (the method's median not reached)
    """
    a, b = _ranked(values), _ranked(baseline)
    if a.size == 0 or b.size == 0:
        raise ValueError("ratio_of_medians needs at least one value per method.")
    median_a = censored_median(values, censored_at, n_resamples=1)
    median_b = censored_median(baseline, baseline_censored_at, n_resamples=1)
    ratio: float | None
    if median_a["median"] is not None and median_b["median"] is not None:
        ratio, relation = median_a["median"] / median_b["median"], "="
    elif median_a["median"] is None and median_b["median"] is not None:
        ratio = None if median_a["bound"] is None else median_a["bound"] / median_b["median"]
        relation = ">"
    elif median_a["median"] is not None and median_b["median"] is None:
        ratio = None if median_b["bound"] is None else median_a["median"] / median_b["bound"]
        relation = "<"
    else:
        ratio, relation = None, None
    rng = np.random.default_rng(seed)
    index_a = rng.integers(0, a.size, size=(n_resamples, a.size))
    index_b = rng.integers(0, b.size, size=(n_resamples, b.size))
    # each resample's medians with the censored seeds at their censoring points (the least they can be)
    # and at +inf (the most): the lower end of the ratio takes the method's least over the baseline's
    # most, the upper end the method's most over the baseline's least
    least_a, least_b = _at_censoring_points(a, censored_at), _at_censoring_points(b, baseline_censored_at)
    with np.errstate(invalid="ignore", divide="ignore"):
        lows = _median(least_a[index_a], axis=1) / _median(b[index_b], axis=1)  # x / inf = 0
        highs = _median(a[index_a], axis=1) / _median(least_b[index_b], axis=1)  # inf / x = inf
    alpha = (1.0 - confidence) / 2.0
    low = float(np.quantile(np.where(np.isnan(lows), 0.0, lows), alpha, method="lower"))  # inf / inf = nan
    high = float(np.quantile(np.where(np.isnan(highs), math.inf, highs), 1.0 - alpha, method="higher"))
    return {
        "ratio": ratio,
        "relation": relation,
        "ci95": [None if math.isinf(low) else low, None if math.isinf(high) else high],
        "n_seeds": [int(a.size), int(b.size)],
    }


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
