"""Time to solve over seeds: censoring, median intervals, method / baseline ratios, tables, plots, archived aggregates."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sb3_ve.benchmark import (
    aggregate,
    at_steps,
    censored_median,
    find_aggregates,
    format_cell,
    format_ratio,
    format_table,
    format_time_cell,
    get_suite,
    load_aggregate,
    plot_subgoal_error,
    plot_suite,
    ratio_of_medians,
    time_to_solve,
    time_to_solve_ratio,
)
from sb3_ve.benchmark.metrics import seed_curves

REPO = Path(__file__).resolve().parents[1]
U_MAZE = "sb3_ve/PointMaze-U-v0"


def test_time_to_solve_of_one_run():
    """The first evaluation at or above the threshold gives the steps and the training clock; never: censored."""
    evaluations = {
        "timesteps": [5_000, 10_000, 15_000, 20_000],
        "train_time_s": [10.0, 21.0, 33.0, 44.0],
        "success_hardest": [0.0, 0.6, 0.4, 0.9],
    }
    assert time_to_solve(evaluations, "success_hardest", 0.5) == {
        "reached": True,
        "steps": 10_000.0,
        "train_time_s": 21.0,
        "censored_at_steps": 20_000.0,
        "censored_at_s": 44.0,
    }
    assert time_to_solve(evaluations, "success_hardest", 0.8)["steps"] == 20_000.0  # first reach, not the dip at 15k
    never = time_to_solve(evaluations, "success_hardest", 0.95)
    assert never["reached"] is False and never["steps"] is None and never["train_time_s"] is None
    assert (never["censored_at_steps"], never["censored_at_s"]) == (20_000.0, 44.0)
    old = {key: value for key, value in evaluations.items() if key != "train_time_s"}  # files from before train_time_s
    assert time_to_solve(old, "success_hardest", 0.5)["train_time_s"] is None
    with pytest.raises(KeyError, match="success_cross_side"):
        time_to_solve(evaluations, "success_cross_side", 0.5)


def test_censored_median_rule():
    """Censored seeds rank last; the median is 'not reached' once its rank falls on one, with the budget as bound."""
    full = censored_median([10.0, 20.0, 30.0], [40.0] * 3)
    assert full["median"] == 20.0 and full["n_reached"] == 3 and 10.0 <= full["ci95"][0] <= 20.0 <= full["ci95"][1] <= 30.0
    one_censored = censored_median([10.0, 20.0, None], [40.0] * 3)
    assert one_censored["median"] == 20.0 and one_censored["n_reached"] == 2
    # more than half censored (odd count): not reached, never the budget as a number
    most = censored_median([10.0, None, None], [40.0, 40.0, 35.0])
    assert most["median"] is None and most["bound"] == 35.0 and most["ci95"][1] is None
    # an even count: half censored is enough (the upper middle value is censored)
    assert censored_median([10.0, 20.0, None, None], [40.0] * 4)["median"] is None
    assert censored_median([10.0, 20.0, 30.0, None], [40.0] * 4)["median"] == 25.0
    # the interval's upper end is 'not reached' when enough resamples have a censored median
    two_of_five = censored_median([10.0, 20.0, 30.0, None, None], [40.0] * 5)
    assert two_of_five["median"] == 30.0 and two_of_five["ci95"][1] is None and two_of_five["ci95"][0] <= 20.0
    assert censored_median([5.0, 6.0, 7.0, 8.0, 9.0]) == censored_median([5.0, 6.0, 7.0, 8.0, 9.0])  # seeded
    with pytest.raises(ValueError, match="at least one"):
        censored_median([])


def test_ratio_of_medians_with_censoring():
    """VE / SAC + HER: a number where both medians are reached, a bound where one is not, undefined where neither is."""
    equal = ratio_of_medians([10.0, 10.0, 10.0], [20.0, 20.0, 20.0])
    assert equal == {"ratio": 0.5, "relation": "=", "ci95": [0.5, 0.5], "n_seeds": [3, 3]}
    spread = ratio_of_medians([10.0, 12.0, 14.0], [20.0, 30.0, 40.0])
    assert spread["ratio"] == pytest.approx(0.4) and spread["ci95"][0] <= 0.4 <= spread["ci95"][1]
    assert spread["ci95"][0] >= 10 / 40 and spread["ci95"][1] <= 14 / 20
    # a censored time is only known to exceed its censoring point: each end takes it where it widens the interval
    slower = ratio_of_medians([None, None, None], [20.0] * 3, [40.0] * 3, [40.0] * 3)
    assert slower["relation"] == ">" and slower["ratio"] == 2.0 and slower["ci95"] == [2.0, None]
    faster = ratio_of_medians([10.0] * 3, [None] * 3, [40.0] * 3, [40.0] * 3)
    assert faster["relation"] == "<" and faster["ratio"] == 0.25 and faster["ci95"] == [0.0, 0.25]
    neither = ratio_of_medians([None] * 3, [None] * 3, [40.0] * 3, [40.0] * 3)
    assert neither["relation"] is None and neither["ci95"] == [0.0, None]
    assert format_ratio(equal) == "0.50 [0.50, 0.50]"
    assert format_ratio(slower) == "> 2.00 [2.00, inf]"
    assert format_ratio(faster) == "< 0.25 [0.00, 0.25]"
    assert format_ratio(neither) == "n/a (neither reaches it)"
    # one censored baseline seed (a baseline that never solves it): the upper end is the method's slowest
    # resampled median over the censoring point, not the 0 of x / inf
    one_seed = ratio_of_medians([10.0, 12.0, 14.0], [None], [40.0] * 3, [40.0])
    assert one_seed["relation"] == "<" and one_seed["ratio"] == pytest.approx(0.3)
    assert one_seed["ci95"] == [0.0, pytest.approx(14.0 / 40.0)]
    # partly censored cells: the interval contains every ratio the censored seeds allow
    mixed = ratio_of_medians([10.0, None, 30.0], [20.0, 25.0, None], [40.0] * 3, [40.0] * 3)
    low, high = mixed["ci95"]
    assert mixed["relation"] == "=" and mixed["ratio"] == pytest.approx(30.0 / 25.0)
    assert low <= 10.0 / 40.0 and high is None  # the method's resampled median can be its censored seed
    with pytest.raises(ValueError, match="one per seed"):
        ratio_of_medians([10.0], [20.0], [40.0, 40.0], [40.0])


def _run(method, seed, success, clock_per_step=0.01, stopped=None):
    steps = [200.0 * (i + 1) for i in range(len(success))]
    evaluations = {
        "timesteps": steps,
        "train_time_s": [clock_per_step * t for t in steps],
        "success_random": list(success),
        "success_hardest": [min(1.0, 2 * s) for s in success],
    }
    return {
        "env": U_MAZE,
        "method": method,
        "seed": seed,
        "timesteps": 1_000,
        "final": {key: values[-1] for key, values in evaluations.items()},
        "evaluations": evaluations,
        "stopped_early": stopped,
    }


def _results():
    stop = {"metric": "success_hardest", "threshold": 0.8, "evaluations": 2, "timesteps": 600}
    return [
        _run("ve", 0, [0.2, 0.5, 0.9, 1.0, 1.0]),
        _run("ve", 1, [0.4, 0.9, 0.9], stopped=stop),  # stopped early at 600 of 1000 steps
        _run("ve", 2, [0.0, 0.1, 0.6, 0.7, 0.7]),
        _run("sac_her", 0, [0.0, 0.0, 0.3, 0.5, 0.6], clock_per_step=0.004),
        _run("sac_her", 1, [0.0, 0.1, 0.2, 0.2, 0.3], clock_per_step=0.004),
        _run("sac_her", 2, [0.0, 0.0, 0.0, 0.1, 0.1], clock_per_step=0.004),
    ]


def test_aggregate_and_table_report_time_to_solve_and_early_stops():
    """The aggregate holds the time to solve and ratios; the table shows them, '> budget' and the early stops."""
    summary = aggregate(get_suite("smoke"), _results())
    ve = summary["time_to_solve"]["results"][U_MAZE]["ve"]["success_random"]
    assert ve["0.5"]["steps"]["median"] == 400.0 and ve["0.5"]["steps"]["n_reached"] == 3
    assert ve["0.8"]["steps"]["median"] == 600.0 and ve["0.8"]["steps"]["n_reached"] == 2
    assert ve["0.5"]["train_time_s"]["median"] == pytest.approx(4.0)
    sac = summary["time_to_solve"]["results"][U_MAZE]["sac_her"]["success_random"]
    assert sac["0.5"]["steps"]["median"] is None and sac["0.5"]["steps"]["bound"] == 1_000.0  # 1 of 3 seeds: not reached
    assert summary["results"][U_MAZE]["ve"]["stopped_early"] == {"seeds": [1], "timesteps": [600], "n_seeds": 3}
    assert summary["results"][U_MAZE]["ve"]["success_random"]["values"] == [1.0, 0.9, 0.7]  # last evaluation is final
    ratio = time_to_solve_ratio(summary, U_MAZE, "success_random", 0.5, "ve", "sac_her")
    assert ratio["relation"] == "<" and ratio["ratio"] == pytest.approx(400 / 1000)
    wall = time_to_solve_ratio(summary, U_MAZE, "success_hardest", 0.5, "ve", "sac_her", "train_time_s")
    assert wall["relation"] == "=" and wall["ratio"] == pytest.approx((0.01 * 400) / (0.004 * 1000))
    assert {entry["unit"] for entry in summary["ratios"]} == {"steps", "train_time_s"}
    assert time_to_solve_ratio(summary, U_MAZE, "success_random", 0.5, "ve", "ve_uniform") is None
    json.dumps(summary, allow_nan=False)  # JSON-safe: "not reached" is None, never inf or nan

    table = format_table([summary])
    assert "| PointMaze-U-v0 | success_random | 0.33 [0.10, 0.60] | 0.87 [0.70, 1.00] (stopped early 1/3) |" in table
    assert "'stopped early k/n'" in table
    assert "| env | success | unit | sac_her | ve | ve / sac_her |" in table
    row = "| PointMaze-U-v0 | random >= 0.5 | env steps | > budget [800, > budget] (1/3) | 400 [400, 600] (3/3) |"
    assert f"{row} < 0.40 [0.00, 0.75] |" in table
    assert "| PointMaze-U-v0 | random >= 0.8 | train s | > budget (0/3) |" in table
    other = format_table([summary], ratios=[("sac_her", "ve")])
    assert "| sac_her / ve |" in other and "ve / sac_her" not in other
    assert format_time_cell(None, "steps") == "n/a"
    # one seed has no interval: the value and "(1 seed)", never a degenerate "[x, x]"
    one = aggregate(get_suite("smoke"), [run for run in _results() if run["seed"] == 0])
    assert format_cell(one["results"][U_MAZE]["ve"]["success_random"]) == "1.00 (1 seed)"
    reached = one["time_to_solve"]["results"][U_MAZE]["ve"]["success_random"]["0.5"]["steps"]
    assert format_time_cell(reached, "steps") == "400 (1/1)"
    ratio = time_to_solve_ratio(one, U_MAZE, "success_random", 0.5, "ve", "sac_her")
    assert ratio["n_seeds"] == [1, 1] and format_ratio(ratio) == "0.50 (1 seed each)"  # 400 / 800 steps


def test_at_steps_averages_the_evaluations_at_exactly_those_steps():
    """Each step's mean is over the seeds evaluated there (a run stopped early has none), with its ms per step."""
    runs = [run for run in _results() if run["method"] == "ve"]
    runs[0]["evaluations"]["subgoal_mse"] = [1.0, 0.8, 0.6, 0.4, 0.2]
    cells = at_steps(runs, ("success_random", "subgoal_mse", "not_a_column"), (400, 1000, 300))
    assert set(cells) == {"400", "1000"}  # nobody was evaluated at step 300
    assert cells["400"]["success_random"]["values"] == [0.5, 0.9, 0.1] and cells["400"]["n_runs"] == 3
    assert cells["400"]["success_random"]["mean"] == pytest.approx(0.5)
    assert cells["1000"]["success_random"]["seeds"] == [0, 2]  # seed 1 stopped at 600
    assert cells["400"]["subgoal_mse"] == {"mean": 0.8, "ci95": [0.8, 0.8], "n_seeds": 1, "values": [0.8], "seeds": [0]}
    assert "not_a_column" not in cells["400"]
    assert cells["1000"]["train_ms_per_step"]["mean"] == pytest.approx(10.0)  # 0.01 s per step


def test_aggregate_and_table_report_the_evaluations_at_report_steps():
    """A suite's report_steps reach aggregate.json and the table: success per step, (k/n) seeds, subgoal error."""
    suite = dataclasses.replace(get_suite("smoke"), report_steps=(400, 1000))
    results = _results()
    for run in results:
        if run["method"] == "ve":
            run["evaluations"]["subgoal_mse"] = [0.5] * len(run["evaluations"]["timesteps"])
            run["evaluations"]["subgoal_mse_midpoint"] = [0.9] * len(run["evaluations"]["timesteps"])
    summary = aggregate(suite, results)
    block = summary["at_steps"]
    assert block["steps"] == [400, 1000] and "bootstrap" in block["rule"]
    assert block["results"][U_MAZE]["sac_her"]["400"]["success_random"]["mean"] == pytest.approx(0.1 / 3)
    json.dumps(summary, allow_nan=False)
    table = format_table([summary])
    assert "Evaluations at 400 and 1k env steps" in table
    header = "| env | method | random at 400 | random at 1k | hardest at 400 | hardest at 1k |"
    assert f"{header} subgoal error at 400 (midpoint) | subgoal error at 1k (midpoint) | train ms / step (to 1k) |" in table
    assert "| PointMaze-U-v0 | ve | 0.50 [0.10, 0.90] | 0.85 [0.70, 1.00] (2/3) |" in table
    assert "| 0.50 (0.90) | 0.50 (0.90) | 10.0 |" in table
    assert "| PointMaze-U-v0 | sac_her |" in table and "| n/a | n/a | 4.0 |" in table
    assert "at_steps" not in aggregate(get_suite("smoke"), _results())  # no report_steps: no block
    with pytest.raises(ValueError, match="report_steps"):
        dataclasses.replace(get_suite("smoke"), report_steps=(0,))


def test_plot_suite_draws_curves_and_time_to_solve(tmp_path):
    """A row per env: curves, time to solve in steps and in seconds; a stopped seed keeps its last value."""
    results = _results()
    summary = aggregate(get_suite("smoke"), results)
    figures = plot_suite(get_suite("smoke"), results, summary, tmp_path)
    assert len(figures) == 2 and len(figures[0].axes) == 3
    assert (tmp_path / "success_random.png").stat().st_size > 5_000
    labels = [tick.get_text() for tick in figures[0].axes[1].get_yticklabels()]
    assert "ve >= 0.8 (2/3)" in labels and "sac_her >= 0.5 (1/3)" in labels
    # env steps read as the tables write them on the curves' and the steps panel's x axes, seconds stay plain
    curves, in_steps, in_seconds = figures[0].axes
    assert curves.xaxis.get_major_formatter()(600.0, 0) == "600" and curves.xaxis.get_major_formatter()(0.0, 0) == "0"
    assert curves.xaxis.get_major_formatter()(20_000.0, 0) == "20k"
    assert in_steps.xaxis.get_major_formatter()(150_000.0, 0) == "150k"
    assert "k" not in in_seconds.xaxis.get_major_formatter()(1500.0, 0)
    steps, values = seed_curves([results[1], results[3]], "success_random")
    assert steps.tolist() == [200.0, 400.0, 600.0, 800.0, 1000.0]
    assert values[0].tolist() == [0.4, 0.9, 0.9, 0.9, 0.9]  # stopped early: its last evaluation is final
    short = dict(results[3], evaluations={k: v[:2] for k, v in results[3]["evaluations"].items()})
    steps, values = seed_curves([short, results[3]], "success_random")
    # a run that did not stop early has no value after its last evaluation
    assert len(steps) == 5 and values[0, :2].tolist() == [0.0, 0.0] and np.isnan(values[0, 2:]).all()


def test_plot_suite_adds_the_subgoal_error_beside_success(tmp_path):
    """Runs that log the planner's subgoal error get a figure of it (planned and midpoint) beside success."""
    results = _results()
    assert plot_subgoal_error(get_suite("smoke"), results, tmp_path) is None  # nobody logs subgoal_mse
    assert not (tmp_path / "subgoal_mse.png").exists()
    for run in results[:3]:  # the VE runs
        n = len(run["evaluations"]["timesteps"])
        run["evaluations"]["subgoal_mse"] = [1.0 / (i + 1) for i in range(n)]
        run["evaluations"]["subgoal_mse_midpoint"] = [0.6] * n
    figures = plot_suite(get_suite("smoke"), results, aggregate(get_suite("smoke"), results), tmp_path)
    assert len(figures) == 3 and (tmp_path / "subgoal_mse.png").stat().st_size > 5_000
    error_ax, success_ax = figures[-1].axes
    labels = error_ax.get_legend_handles_labels()[1]
    assert labels == ["ve: planned (3 seeds)", "ve: (s + g) / 2 (3 seeds)"]  # sac_her logs no subgoal error
    planned = error_ax.get_lines()[0].get_ydata()
    assert planned[0] == pytest.approx(1.0) and planned[-1] == pytest.approx(np.mean([0.2, 1 / 3, 0.2]))
    assert success_ax.get_title().endswith("success_hardest")


def test_archived_v1_aggregates_stay_readable(tmp_path):
    """The committed v1 suites (aggregates without runs) are archived, labelled as such, with their numbers."""
    files = find_aggregates(REPO / "benchmarks" / "results")
    names = {path.parent.name for path in files}
    assert {"pointmaze-v1", "stitch-u-v1", "antmaze-u-v1"} <= names
    assert all(path.parent.parent.name == "archive" for path in files if path.parent.name.endswith("-v1"))
    summaries = [load_aggregate(path) for path in files]
    table = format_table(summaries)
    assert "### pointmaze (archived: suite v1, superseded)" in table
    assert "| PointMaze-U-v0 | success_random | 0.71 [0.60, 0.82] | 0.75 [0.74, 0.76] |" in table
    archived = format_table([summary for summary in summaries if summary["archived"]])
    headings = [line for line in archived.splitlines() if line.startswith("### ")]
    assert all("(archived: suite v1, superseded)" in line or "(archived: suite v2, superseded)" in line for line in headings)
    assert "### pointmaze (archived: suite v2, superseded)" in headings
    assert find_aggregates(REPO / "benchmarks" / "results", archived=False) == [p for p in files if "archive" not in p.parts]

    broken = tmp_path / "aggregate.json"
    broken.write_text("{not json")
    with pytest.raises(ValueError, match=str(broken)):
        load_aggregate(broken)
    broken.write_text("[]")
    with pytest.raises(ValueError, match=r"not an aggregate\.json"):
        load_aggregate(broken)


def test_archived_runs_of_methods_no_suite_runs_stay_readable(capsys):
    """
    pointmaze v2's extra U cells (methods no current suite runs, so not in METHODS) keep their settings in their
    result.json: their runs, their aggregate and the archive's table read without a METHODS entry.
    """
    from sb3_ve.benchmark import METHODS, main, read_results

    archive = REPO / "benchmarks" / "results" / "archive" / "pointmaze-v2"
    retired = {"ve_subgoal_freq2", "ve_n_step5", "sac_her_n_step5"}
    assert not retired & set(METHODS)
    runs = [run for run in read_results(archive) if run["method"] in retired]
    assert {run["method"] for run in runs} == retired
    assert all(run["spec"]["method"] == run["method"] and run["spec"]["hyperparams"] for run in runs)
    assert all("success_hardest" in run["evaluations"] for run in runs)
    summary = load_aggregate(archive / "aggregate.json")
    assert retired <= set(summary["results"][U_MAZE])
    main(["--table", "--results-dir", str(REPO / "benchmarks" / "results")])
    table = capsys.readouterr().out
    block = table[table.index("### pointmaze (archived: suite v2, superseded)") :]
    header = next(line for line in block.splitlines() if line.startswith("| env | metric |"))
    assert all(f" {name} |" in header for name in retired)


def test_find_aggregates_lists_the_main_suites_first(tmp_path):
    """Suites in the order of SUITES (pointmaze before the planner suites), other folders after them, archived last."""
    for folder in ("zzz", "planner-u", "pointmaze", "archive/pointmaze-v1", "stitch-u"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "aggregate.json").write_text("{}")
    names = [str(path.parent.relative_to(tmp_path)) for path in find_aggregates(tmp_path)]
    assert names == ["pointmaze", "stitch-u", "planner-u", "zzz", "archive/pointmaze-v1"]
