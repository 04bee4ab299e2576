"""
Reports of aggregates: Markdown tables (``--table``), the README's generated section and the status
table (``--status``). The figures are in :mod:`sb3_ve.benchmark.plotting`.

Which aggregates: :func:`find_aggregates` lists the committed suites (``benchmarks/results/<suite>/``)
and the archived versions (``benchmarks/results/archive/<suite>-v<version>/``); tables label archived
ones as such, so an old suite version is never mistaken for the current one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_ve.benchmark.aggregation import TIME_UNITS, time_to_solve_ratio
from sb3_ve.benchmark.suites import SUITES

#: markers of the generated results section of a Markdown file (``--update-readme``)
RESULTS_BEGIN, RESULTS_END = "<!-- benchmark-results:begin -->", "<!-- benchmark-results:end -->"
#: how a censored time (not reached within the budget) is shown
NOT_REACHED = "> budget"
UNIT_LABELS = {"steps": "env steps", "train_time_s": "train s"}


# ---------------------------------------------------------------------------------------------- files
def find_aggregates(results_dir: str | Path, archived: bool = True) -> list[Path]:
    """
    The ``aggregate.json`` files of a results folder: ``<suite>/aggregate.json`` in the order of
    :data:`~sb3_ve.benchmark.suites.SUITES` (the main suites first; other folders after them, by name),
    then (``archived``) ``archive/<suite>-v<version>/aggregate.json``.

    :param results_dir: e.g. ``benchmarks/results`` or ``logs/benchmarks``
    :param archived: include the archived suite versions
    """
    order = {name: i for i, name in enumerate(SUITES)}
    root = Path(results_dir)
    files = sorted(
        (path for path in root.glob("*/aggregate.json") if path.parent.name != "archive"),
        key=lambda path: (order.get(path.parent.name, len(order)), path.parent.name),
    )
    if archived:
        files += sorted(root.glob("archive/*/aggregate.json"))
    return files


def load_aggregate(path: str | Path) -> dict[str, Any]:
    """
    Read an ``aggregate.json``, with ``"archived"`` (it lies under an ``archive/`` folder) and
    ``"suite_version"`` (1 for the files written before suites had versions) set.

    :param path: the file
    :raises ValueError: for a file that is not an aggregate (the file is named)
    """
    path = Path(path)
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON ({error}).") from error
    if not isinstance(summary, dict) or "results" not in summary or "suite" not in summary:
        raise ValueError(f"{path} is not an aggregate.json of python -m sb3_ve.benchmark (no 'suite' and 'results').")
    summary.setdefault("suite_version", 1)
    summary["archived"] = "archive" in path.parts
    return summary


# ---------------------------------------------------------------------------------------------- cells
def format_cell(cell: Mapping[str, Any] | None, digits: int = 2, with_seeds: bool = False) -> str:
    """
    One aggregate cell as ``mean [low, high]`` (95 % bootstrap interval), or ``n/a``; a cell of one seed
    is ``value (1 seed)``, since resampling one seed gives no interval.

    :param cell: an ``aggregate.json`` cell with ``mean``, ``ci95`` and ``n_seeds``, or None
    :param digits: decimals
    :param with_seeds: append ``(n seeds)``
    :return: the text
    """
    if cell is None:
        return "n/a"
    if cell.get("n_seeds") == 1:
        return f"{cell['mean']:.{digits}f} (1 seed)"
    low, high = cell["ci95"]
    text = f"{cell['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
    return f"{text} ({cell.get('n_seeds', '?')} seeds)" if with_seeds else text


def format_amount(value: float | None, unit: str) -> str:
    """
    A time to solve: ``25k`` env steps, ``312 s``; None (not reached) is :data:`NOT_REACHED`.

    :param value: the value, or None
    :param unit: ``steps`` or ``train_time_s``
    """
    if value is None:
        return NOT_REACHED
    if unit == "steps":
        return f"{value / 1000:g}k" if value >= 1000 else f"{value:g}"
    return f"{value:.0f} s"


def format_time_cell(stat: Mapping[str, Any] | None, unit: str) -> str:
    """
    A median time to solve with its interval and the seeds that reached it: ``25k [20k, 30k] (5/5)``.

    :param stat: a :func:`~sb3_ve.benchmark.metrics.censored_median` result, or None
    :param unit: ``steps`` or ``train_time_s``
    """
    if stat is None:
        return "n/a"
    low, high = stat["ci95"]
    seeds = f"({stat['n_reached']}/{stat['n_seeds']})"
    # no resample reaches it (an interval "[> budget, > budget]" says nothing more), or one seed (no interval)
    if (low is None and high is None) or stat["n_seeds"] == 1:
        return f"{format_amount(stat['median'], unit)} {seeds}"
    return f"{format_amount(stat['median'], unit)} [{format_amount(low, unit)}, {format_amount(high, unit)}] {seeds}"


def format_ratio(ratio: Mapping[str, Any] | None, digits: int = 2) -> str:
    """
    A ratio of medians: ``0.62 [0.40, 1.10]``; ``> 1.3 [...]`` / ``< 0.5 [...]`` where one median is
    not reached (the ratio is then a bound); ``n/a`` where neither is; an unbounded end is ``inf``; no
    interval, ``(1 seed each)``, where both sides have one seed.

    :param ratio: a :func:`~sb3_ve.benchmark.metrics.ratio_of_medians` result, or None
    :param digits: decimals
    """
    if ratio is None:
        return "n/a"
    if ratio["relation"] is None:
        return "n/a (neither reaches it)"
    low, high = ratio["ci95"]
    interval = "[" + ", ".join("inf" if end is None else f"{end:.{digits}f}" for end in (low, high)) + "]"
    if ratio.get("n_seeds") == [1, 1]:  # resampling one seed per side gives no interval
        interval = "(1 seed each)"
    if ratio["ratio"] is None:
        return f"{ratio['relation']} ? {interval}"
    prefix = "" if ratio["relation"] == "=" else f"{ratio['relation']} "
    return f"{prefix}{ratio['ratio']:.{digits}f} {interval}"


def short_env(env: str) -> str:
    """The env id without the package prefix: ``sb3_ve/PointMaze-U-v0`` -> ``PointMaze-U-v0``."""
    return env.removeprefix("sb3_ve/")


def task_label(metric: str) -> str:
    """The task of a success metric: ``success_cross_side`` -> ``cross-side``."""
    return metric.removeprefix("success_").replace("_", "-")


def heading(summary: Mapping[str, Any]) -> str:
    """
    The title of an aggregate: ``pointmaze (suite v2)``, or ``pointmaze (archived: suite v1, superseded)``.

    :param summary: an aggregate (:func:`load_aggregate`)
    """
    version = summary.get("suite_version", 1)
    if summary.get("archived"):
        return f"{summary['suite']} (archived: suite v{version}, superseded)"
    return f"{summary['suite']} (suite v{version})"


def _ratio_pairs(summary: Mapping[str, Any], ratios: Sequence[tuple[str, str]] | None) -> list[tuple[str, str]]:
    if ratios is not None:
        return [(str(a), str(b)) for a, b in ratios]
    pairs: list[tuple[str, str]] = []
    for entry in summary.get("ratios", []):
        pair = (entry["method"], entry["baseline"])
        if pair not in pairs:
            pairs.append(pair)
    return pairs


def _methods(results: Mapping[str, Mapping[str, Any]]) -> list[str]:
    return sorted({method for by_method in results.values() for method in by_method})


def final_note(summary: Mapping[str, Any]) -> str:
    """
    The sentence above the final-evaluation table: budgets, seeds, interval, early stops.

    :param summary: an aggregate
    """
    results = summary["results"]
    seeds = sorted(
        {cell[m]["n_seeds"] for by in results.values() for cell in by.values() for m in summary["metrics"] if m in cell}
    )
    steps = sorted({t for by in results.values() for cell in by.values() for t in cell.get("timesteps", [])})
    stopped = any("stopped_early" in cell for by in results.values() for cell in by.values())
    return (
        f"Final evaluation after {', '.join(f'{t:,}' for t in steps)} env steps; mean over "
        f"{'/'.join(map(str, seeds))} seeds [95% bootstrap interval]"
        + ("; '(1 seed)': a single seed, which has no interval" if 1 in seeds else "")
        + (
            "; 'stopped early k/n': k of the n seeds met the suite's early-stop rule and count with their last evaluation"
            if stopped
            else ""
        )
        + "."
    )


def final_rows(summary: Mapping[str, Any], digits: int = 2) -> tuple[list[str], list[list[str]]]:
    """
    The final-evaluation table: a row per env and metric, a column per method (``mean [low, high]``).

    :param summary: an aggregate
    :param digits: decimals
    :return: (header, rows) of text cells
    """
    results = summary["results"]
    methods = _methods(results)
    rows = []
    for env in sorted(results):
        for metric in summary["metrics"]:
            cells = [short_env(env), metric]
            for method in methods:
                cell = results[env].get(method, {})
                text = format_cell(cell.get(metric), digits)
                if "stopped_early" in cell and metric in cell:
                    info = cell["stopped_early"]
                    text += f" (stopped early {len(info['seeds'])}/{info['n_seeds']})"
                cells.append(text)
            rows.append(cells)
    return ["env", "metric", *methods], rows


#: the sentence above a time-to-solve table
TIME_NOTE = (
    "Time to solve: median over seeds [95% bootstrap interval] (seeds that reached it / seeds) of the env steps and of "
    "the training wall-clock without evaluation until the success rate first reaches the threshold; "
    f"'{NOT_REACHED}': not reached within the budget (runs that never reach it are censored at their budget; rule in "
    "sb3_ve.benchmark.aggregation); last columns: the ratio of the medians (below 1: faster than the baseline)."
)


def time_rows(
    summary: Mapping[str, Any], ratios: Sequence[tuple[str, str]] | None = None
) -> tuple[list[str], list[list[str]]]:
    """
    The time-to-solve table of an aggregate: a row per env, success metric, threshold and unit, a
    column per method and per (method, baseline) ratio.

    :param summary: an aggregate with ``time_to_solve`` (without: no rows)
    :param ratios: (method, baseline) pairs with a ratio column (default: the suite's pairs, e.g. VE / SAC + HER,
        VE / RIS, VE / GCSL)
    :return: (header, rows) of text cells
    """
    times = summary.get("time_to_solve")
    if not times:
        return [], []
    results = times["results"]
    methods = _methods(results)
    pairs = [pair for pair in _ratio_pairs(summary, ratios) if pair[0] in methods and pair[1] in methods]
    rows = []
    metrics = [metric for metric in summary["metrics"] if metric.startswith("success_")]
    for env in sorted(results):
        for metric in metrics:
            for threshold in times["thresholds"]:
                key = f"{threshold:g}"
                for unit in TIME_UNITS:
                    cells = [
                        format_time_cell(results[env].get(method, {}).get(metric, {}).get(key, {}).get(unit), unit)
                        for method in methods
                    ]
                    if all(cell == "n/a" for cell in cells):
                        continue
                    cells += [format_ratio(time_to_solve_ratio(summary, env, metric, threshold, a, b, unit)) for a, b in pairs]
                    rows.append([short_env(env), f"{task_label(metric)} >= {key}", UNIT_LABELS[unit], *cells])
    return ["env", "success", "unit", *methods, *(f"{a} / {b}" for a, b in pairs)], rows


def _steps_label(step: str) -> str:
    return format_amount(float(step), "steps")


def at_steps_note(summary: Mapping[str, Any]) -> str:
    """
    The sentence above the "at steps" table (:func:`at_steps_rows`).

    :param summary: an aggregate with ``at_steps``
    """
    labels = [_steps_label(str(step)) for step in summary["at_steps"]["steps"]]
    steps = " and ".join(labels) if len(labels) <= 2 else f"{', '.join(labels[:-1])} and {labels[-1]}"
    return (
        f"Evaluations at {steps} env steps: mean over seeds [95% bootstrap interval], '(k/n)' where only k of the cell's "
        "n runs have that evaluation (stopped early or not run that far); subgoal error: squared distance of pi^h's "
        "planned subgoals to the oracle's on the evaluation states (`subgoal_mse`, mean over seeds), with the "
        "straight-line midpoint (s + g) / 2's on the same states; train ms / step: training wall-clock without "
        "evaluation per env step up to the last of these steps (env and gradient steps together)."
    )


def at_steps_rows(summary: Mapping[str, Any], digits: int = 2) -> tuple[list[str], list[list[str]]]:
    """
    The "at steps" table of an aggregate (e.g. an ablation's success at 10k and 20k, the planner's subgoal
    error, the cost of a step): a row per env and method, a column per success metric and step, per step for
    the subgoal error, and the training ms per env step at the last step.

    :param summary: an aggregate with ``at_steps`` (without: no rows)
    :param digits: decimals
    :return: (header, rows) of text cells
    """
    block = summary.get("at_steps")
    if not block:
        return [], []
    steps = [str(step) for step in block["steps"]]
    results = block["results"]
    metrics = [metric for metric in summary["metrics"] if metric.startswith("success_")]
    with_subgoals = any(
        "subgoal_mse" in cell for by_method in results.values() for cells in by_method.values() for cell in cells.values()
    )

    def text(cell: Mapping[str, Any], metric: str) -> str:
        value = cell.get(metric)
        if value is None:
            return "n/a"
        if value["n_seeds"] < cell["n_runs"]:  # (k/n): k of the n runs were evaluated at this step
            body = f"{value['mean']:.{digits}f}" if value["n_seeds"] == 1 else format_cell(value, digits)
            return f"{body} ({value['n_seeds']}/{cell['n_runs']})"
        return format_cell(value, digits)

    header = ["env", "method"]
    header += [f"{task_label(metric)} at {_steps_label(step)}" for metric in metrics for step in steps]
    if with_subgoals:
        header += [f"subgoal error at {_steps_label(step)} (midpoint)" for step in steps]
    header.append(f"train ms / step (to {_steps_label(steps[-1])})")
    rows = []
    for env in sorted(results):
        for method in sorted(results[env]):
            cells = results[env][method]
            row = [short_env(env), method]
            row += [text(cells[step], metric) if step in cells else "n/a" for metric in metrics for step in steps]
            if with_subgoals:
                for step in steps:
                    planned = cells.get(step, {}).get("subgoal_mse")
                    midpoint = cells.get(step, {}).get("subgoal_mse_midpoint")
                    if planned is None:
                        row.append("n/a")
                    else:
                        row.append(
                            f"{planned['mean']:.{digits}f}"
                            + (f" ({midpoint['mean']:.{digits}f})" if midpoint is not None else "")
                        )
            clock = cells.get(steps[-1], {}).get("train_ms_per_step")
            row.append("n/a" if clock is None else f"{clock['mean']:.1f}")
            rows.append(row)
    return header, rows


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """
    A Markdown table.

    :param header: column names
    :param rows: text cells
    :return: its lines
    """
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def format_table(
    aggregates: Sequence[Mapping[str, Any]], digits: int = 2, ratios: Sequence[tuple[str, str]] | None = None
) -> str:
    """
    Markdown tables of aggregates: per suite, the final evaluation (:func:`final_rows`), where
    measured the time to solve with the ratios (:func:`time_rows`), and for suites with ``report_steps``
    the evaluations at those steps (:func:`at_steps_rows`). Archived suite versions are
    labelled as such (:func:`heading`).

    :param aggregates: contents of ``aggregate.json`` files (:func:`load_aggregate` adds the labels)
    :param digits: decimals
    :param ratios: (method, baseline) pairs of the time-to-solve ratios (default: each suite's, e.g. VE / SAC + HER,
        VE / RIS, VE / GCSL)
    :return: Markdown text
    """
    lines: list[str] = []
    for summary in aggregates:
        lines += [f"### {heading(summary)}", "", final_note(summary), "", *markdown_table(*final_rows(summary, digits)), ""]
        header, rows = time_rows(summary, ratios)
        if rows:
            lines += [TIME_NOTE, "", *markdown_table(header, rows), ""]
        elif not summary.get("archived"):
            lines += ["No time to solve: the runs' evaluations.csv files are not part of this aggregate.", ""]
        header, rows = at_steps_rows(summary, digits)
        if rows:
            lines += [at_steps_note(summary), "", *markdown_table(header, rows), ""]
    return "\n".join(lines)


def format_status(status: Mapping[str, Any], jobs: int = 1) -> str:
    """
    A suite folder's share of its matrix (:func:`~sb3_ve.benchmark.status.suite_status`) as text: a
    summary line with the estimated cost of the runs still to do, and a Markdown table per cell.

    :param status: the output of :func:`~sb3_ve.benchmark.status.suite_status`
    :param jobs: runs side by side, for the wall-clock estimate
    :return: Markdown text
    """
    cells = status["cells"]
    n_runs = sum(len(c["finished"]) + len(c["missing"]) + len(c["other_settings"]) for c in cells)
    n_finished = sum(len(c["finished"]) for c in cells)
    unknown = sum(len(c["missing"]) + len(c["other_settings"]) for c in cells if c["missing_s"] is None)
    cost = sum(c["missing_s"] for c in cells if c["missing_s"] is not None) / 3600
    summary = (
        f"Suite {status['suite']} (v{status['version']}) in {status['folder']}: {n_finished} of {n_runs} runs finished, "
        f"{n_runs - n_finished} to run"
    )
    if n_runs > n_finished and unknown == n_runs - n_finished:
        summary += ", none of them estimated (no finished run in the folder to go by)"
    elif n_runs > n_finished:
        summary += f", about {cost:.1f} h of runs" + (f" ({cost / jobs:.1f} h with {jobs} jobs)" if jobs > 1 else "")
        summary += " estimated from the finished runs (column 'to run: estimate from'; early stops not foreseen)"
        summary += f"; {unknown} run(s) without an estimate" if unknown else ""
    rows = []
    for cell in cells:
        missing = " ".join(map(str, cell["missing"])) or "-"
        if cell["other_settings"]:
            missing += f"; made with other settings (delete to rerun): {' '.join(map(str, cell['other_settings']))}"
        times = cell["wall_time_s"]
        estimate = "-" if not cell["estimated_from"] else f"{cell['missing_s'] / 3600:.1f} h ({cell['estimated_from']})"
        rows.append(
            [
                short_env(cell["env"]),
                cell["method"],
                format_amount(float(cell["timesteps"]), "steps"),
                " ".join(map(str, cell["finished"])) or "-",
                missing,
                f"{float(np.median(times)):.0f} s" if times else "-",
                estimate,
                " ".join(commit[:7] for commit in cell["commits"]) or "-",
            ]
        )
    header = ["env", "method", "budget", "finished seeds", "to run", "s per run (median)", "to run: estimate from", "commits"]
    return "\n".join([summary + ".", "", *markdown_table(header, rows)])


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
