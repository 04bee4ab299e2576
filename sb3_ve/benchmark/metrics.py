"""
Statistics over seeds: the percentile-bootstrap interval of a mean, the time to solve of one run, the
median of a right-censored time over seeds and the ratio of two such medians, and the alignment of the
seeds' learning curves. :mod:`sb3_ve.benchmark.aggregation` applies them to a suite's runs.

Means (:func:`bootstrap_ci`): a 95 % percentile-bootstrap interval of the mean over seeds (10,000
resamples, seeded).

Time to solve (:func:`time_to_solve`): for a success metric and a threshold, the env steps, and the
training wall-clock without evaluation (``train_time_s`` of :class:`~sb3_ve.callbacks.GoalEvalCallback`),
at the first evaluation whose success is ``>= threshold``. A run that never gets there is **censored** at
its last evaluation (its budget, or where it stopped early): it is recorded as "not reached by
``censored_at``", never as a number.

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

Learning curves (:func:`seed_curves`): the seeds' evaluations on the union of their evaluation steps,
each seed carrying its last evaluation forward, and a run stopped early its final one to the end (the
rule is in the function's docstring).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: bootstrap resamples of the confidence intervals
N_BOOTSTRAP = 10_000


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


# ---------------------------------------------------------------------------------------------- learning curves
def seed_curves(runs: Sequence[Mapping[str, Any]], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """
    The seeds' curves of a metric on the union of their evaluation steps, as both plotters draw them
    (:func:`sb3_ve.benchmark.plotting.plot_suite`, :func:`sb3_ve.plot.plot_learning_curves`).

    Alignment: the steps are every step at which any seed was evaluated. A seed's value at a step is
    its last evaluation at or before it (seeds evaluated at other steps carry their latest value; a seed
    has no value before its first evaluation). After a seed's last evaluation its value is kept when it
    stopped early, since its last evaluation is its final one, as the suite's tables count it, and is NaN
    otherwise (a shorter or unfinished run says nothing about later steps). Runs without the metric are
    left out. Averages over seeds are then taken over the seeds with a value (``np.nanmean``).

    :param runs: results with ``"evaluations"`` (column -> values, :func:`sb3_ve.callbacks.read_evaluations`)
        and ``"stopped_early"`` (truthy for a run its stop rule ended early)
    :param metric: the column
    :return: steps (T,), values (n_seeds, T) with NaN where a seed has no value
    """
    curves = [run["evaluations"] for run in runs if metric in run.get("evaluations", {})]
    stopped = [bool(run.get("stopped_early")) for run in runs if metric in run.get("evaluations", {})]
    if not curves:
        return np.zeros(0), np.zeros((0, 0))
    steps = np.array(sorted({float(t) for curve in curves for t in curve["timesteps"]}))
    values = np.full((len(curves), len(steps)), np.nan)
    for row, (curve, stop) in enumerate(zip(curves, stopped, strict=True)):
        own = np.asarray(curve["timesteps"], dtype=float)
        index = np.searchsorted(own, steps, side="right") - 1
        inside = (index >= 0) & ((steps <= own[-1]) | stop)
        values[row, inside] = np.asarray(curve[metric], dtype=float)[index[inside]]
    return steps, values
