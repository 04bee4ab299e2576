"""
Figures of a suite's runs: learning curves (mean over seeds, +- one standard deviation, seeds aligned by
:func:`~sb3_ve.benchmark.metrics.seed_curves`) with the time to solve next to them (:func:`plot_suite`),
and the planner's subgoal error beside success (:func:`plot_subgoal_error`). ``python -m sb3_ve.benchmark``
writes them to ``<suite>/plots/``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_ve.benchmark.metrics import seed_curves
from sb3_ve.benchmark.report import format_amount, short_env, task_label
from sb3_ve.benchmark.suites import Suite

#: columns of ``evaluations.csv`` with the planner's subgoal error to the oracle midpoints (VESAC on mazes):
#: pi^h's planned subgoals, and the straight-line midpoint (s + g) / 2 on the same states
SUBGOAL_ERROR, MIDPOINT_ERROR = "subgoal_mse", "subgoal_mse_midpoint"


def _steps_axis(ax: Any) -> None:
    """Env steps on the x axis as the tables write them, ``0, 20k, 40k, ...`` (plain numbers run together at 150k)."""
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: format_amount(x, "steps")))


def _time_panel(
    ax: Any, cells: Mapping[str, Any], methods: Sequence[str], colors: Mapping[str, str], unit: str, limit: float
) -> None:
    """Median (marker) and interval (line) per method and threshold; censored: a '>' marker at the budget."""
    labels = []
    y = 0
    for method in methods:
        for key, cell in sorted(cells.get(method, {}).items()):
            stat = cell.get(unit)
            if stat is None:
                continue
            low, high = stat["ci95"]
            low_x = limit if low is None else low
            high_x = limit if high is None else high
            ax.plot([low_x, high_x], [y, y], color=colors[method], linewidth=2, alpha=0.6)
            if stat["median"] is None:
                ax.plot([limit], [y], marker=">", color=colors[method], markersize=9, linestyle="none")
            else:
                ax.plot([stat["median"]], [y], marker="o", color=colors[method], markersize=7, linestyle="none")
            labels.append(f"{method} >= {key} ({stat['n_reached']}/{stat['n_seeds']})")
            y += 1
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize="small")
    ax.set_ylim(-0.7, max(len(labels), 1) - 0.3)
    ax.set_xlim(0, limit * 1.04 if limit > 0 else 1)
    ax.axvline(limit, color="0.5", linestyle=":", linewidth=1)
    ax.set_xlabel(("env steps" if unit == "steps" else "training s, no evaluation") + " ('>': not reached)")
    if unit == "steps":
        _steps_axis(ax)
    ax.grid(alpha=0.3, axis="x")


def _mean_curve(ax: Any, runs: Sequence[Mapping[str, Any]], metric: str, color: str, label: str, **style: Any) -> None:
    """Mean over the runs' seeds of a metric with a band of +- one standard deviation (nothing if no run has it)."""
    steps, values = seed_curves(runs, metric)
    if steps.size == 0:
        return
    with warnings.catch_warnings():  # all-NaN columns: "mean of empty slice"
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
    ax.plot(
        steps,
        mean,
        color=color,
        marker="o",
        markersize=3,
        label=f"{label} ({len(values)} seed{'s' if len(values) > 1 else ''})",
        **style,
    )
    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)


def _finish_curves(ax: Any, title: str, budget: float, success: bool = False) -> None:
    """Title, x axis over the budget, grid and legend of a learning-curve panel; success in [0, 1]."""
    ax.set_title(title)
    ax.set_xlabel("environment steps")
    ax.set_xlim(0, budget * 1.04)
    _steps_axis(ax)
    if success:
        ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small")


def _save(fig: Any, out: str | Path | None, name: str) -> None:
    """Lay out and (with a folder) write ``<out>/<name>.png``."""
    fig.tight_layout()
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        fig.savefig(Path(out) / f"{name}.png", dpi=100)


def _env_grid(
    results: Sequence[Mapping[str, Any]], envs: Sequence[str], n_cols: int, panel_size: tuple[float, float]
) -> tuple[Any, list[tuple[str, Any, list[Mapping[str, Any]], float]]]:
    """
    A figure with a row of ``n_cols`` panels per env: the figure and, per row, ``(env, axes of the row,
    the env's runs, its budget)`` (the largest ``timesteps`` of its runs).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(panel_size[0] * n_cols, panel_size[1] * len(envs)))
    axes = fig.subplots(len(envs), n_cols, squeeze=False)
    rows = []
    for row, env in enumerate(envs):
        runs = [run for run in results if run["env"] == env]
        rows.append((env, axes[row], runs, float(max(run["timesteps"] for run in runs))))
    return fig, rows


def plot_subgoal_error(suite: Suite, results: Sequence[Mapping[str, Any]], out: str | Path | None = None) -> Any | None:
    """
    The planner's subgoal error beside success: a row per env with the squared xy error of
    pi^h's planned subgoals to the oracle's (``subgoal_mse``) of every method that logs it, the error of
    the straight-line midpoint (s + g) / 2 on the same evaluation states (``subgoal_mse_midpoint``,
    dashed), and next to it the same methods' success curves (``success_hardest``, else the suite's first
    success metric). Means over seeds with a band of +- one standard deviation.

    :param suite: the suite
    :param results: the runs, with ``"evaluations"`` (:func:`~sb3_ve.benchmark.store.read_results`)
    :param out: folder of the PNG (``subgoal_mse.png``); None: do not save
    :return: the matplotlib figure, or None when no run logs ``subgoal_mse``
    """
    planned = [run for run in results if SUBGOAL_ERROR in run.get("evaluations", {})]
    if not planned:
        return None
    success = [metric for metric in suite.metrics if metric.startswith("success_")]
    success_metric = "success_hardest" if "success_hardest" in success else (success[0] if success else None)
    envs = sorted({run["env"] for run in planned})
    methods = sorted({run["method"] for run in planned})
    colors = {method: f"C{i % 10}" for i, method in enumerate(sorted({run["method"] for run in results}))}
    fig, rows = _env_grid(planned, envs, 2 if success_metric else 1, (5.6, 3.8))
    for env, axes, runs, budget in rows:
        ax = axes[0]
        for method in methods:
            own = [run for run in runs if run["method"] == method]
            _mean_curve(ax, own, SUBGOAL_ERROR, colors[method], f"{method}: planned")
            _mean_curve(ax, own, MIDPOINT_ERROR, colors[method], f"{method}: (s + g) / 2", linestyle="--", alpha=0.7)
            if success_metric:
                _mean_curve(axes[1], own, success_metric, colors[method], method)
        _finish_curves(ax, f"{short_env(env)}: subgoal error to the oracle", budget)
        ax.set_ylabel("squared xy error")
        ax.set_ylim(bottom=0)
        if success_metric:
            _finish_curves(axes[1], f"{short_env(env)}: {success_metric}", budget, success=True)
    fig.suptitle(f"{suite.name} (v{suite.version}): planned subgoals against the oracle's, beside success")
    _save(fig, out, SUBGOAL_ERROR)
    return fig


def plot_suite(
    suite: Suite, results: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], out: str | Path | None = None
) -> list[Any]:
    """
    One figure per metric of the suite: a row per env with the learning curves (mean over seeds with
    a band of +- one standard deviation; runs stopped early keep their last value) and, for success
    metrics, the time to solve next to them, in env steps (same axis as the curves) and in training
    seconds without evaluation (median and 95 % interval per method and threshold); and, when runs log
    the planner's subgoal error, :func:`plot_subgoal_error`'s figure last.

    :param suite: the suite
    :param results: the runs, with ``"evaluations"`` (:func:`~sb3_ve.benchmark.store.read_results`)
    :param summary: their aggregate (:func:`~sb3_ve.benchmark.aggregation.aggregate`)
    :param out: folder of the PNGs (``<metric>.png``, ``subgoal_mse.png``); None: do not save
    :return: the matplotlib figures
    """
    envs = sorted({run["env"] for run in results})
    methods = sorted({run["method"] for run in results})
    colors = {method: f"C{i % 10}" for i, method in enumerate(methods)}
    times = summary.get("time_to_solve", {}).get("results", {})
    figures = []
    for metric in suite.metrics:
        with_times = metric.startswith("success_") and bool(times)
        fig, rows = _env_grid(results, envs, 3 if with_times else 1, (5.2, 3.6))
        for env, axes, runs, budget in rows:
            ax = axes[0]
            for method in methods:
                _mean_curve(ax, [run for run in runs if run["method"] == method], metric, colors[method], method)
            if metric.startswith("success"):
                for threshold in suite.solve_thresholds:
                    ax.axhline(threshold, color="0.6", linestyle="--", linewidth=0.8)
            _finish_curves(ax, f"{short_env(env)}: {metric}", budget, success=metric.startswith("success"))
            if with_times:
                cells = {method: times.get(env, {}).get(method, {}).get(metric, {}) for method in methods}
                _time_panel(axes[1], cells, methods, colors, "steps", budget)
                axes[1].set_title(f"time to solve, {task_label(metric)} (env steps)")
                limits = [
                    seed["censored_at_s"]
                    for by_key in cells.values()
                    for cell in by_key.values()
                    for seed in cell.get("per_seed", [])
                    if seed.get("censored_at_s") is not None
                ]
                _time_panel(axes[2], cells, methods, colors, "train_time_s", max(limits, default=1.0))
                axes[2].set_title(f"time to solve, {task_label(metric)} (training s)")
        fig.suptitle(f"{suite.name} (v{suite.version}): {metric}, mean +- std over seeds; time to solve: median [95% CI]")
        _save(fig, out, metric)
        figures.append(fig)
    subgoal_figure = plot_subgoal_error(suite, results, out)
    if subgoal_figure is not None:
        figures.append(subgoal_figure)
    return figures
