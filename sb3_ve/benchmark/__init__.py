"""
The benchmark: a suite's method x env x seed matrix of ``python -m sb3_ve.train`` runs, resumable, on local
processes or Ray tasks, with the committed results it produces, their aggregation over seeds (final values,
time to solve with censoring, ratios), tables and plots.

``python -m sb3_ve.benchmark --list`` prints every suite (its envs, each env's methods and seeds, budgets,
evaluation schedule and stop rules) and every method with its description; ``--help`` lists the commands.

Modules, each with one job (none imports one listed after it):

* :mod:`sb3_ve.benchmark.suites`: what is run: methods (:data:`~sb3_ve.benchmark.suites.METHODS`), suites
  (:data:`~sb3_ve.benchmark.suites.SUITES`), their budgets and hyperparameter overrides;
* :mod:`sb3_ve.benchmark.metrics`: statistics over seeds: bootstrap intervals, time to solve, censored
  medians and their ratios, the alignment of the seeds' learning curves;
* :mod:`sb3_ve.benchmark.aggregation`: a suite's ``aggregate.json`` from its runs, with those statistics;
* :mod:`sb3_ve.benchmark.report`: Markdown tables (``--table``), the README's generated section, the status
  table;
* :mod:`sb3_ve.benchmark.plotting`: a suite's figures: learning curves with the time to solve, the
  subgoal error beside success;
* :mod:`sb3_ve.benchmark.matrix`: one :class:`~sb3_ve.benchmark.matrix.RunSpec` per run of a suite
  (:func:`~sb3_ve.benchmark.matrix.build_matrix`);
* :mod:`sb3_ve.benchmark.store`: the folders (experiments under ``logs/benchmarks/``, committed results
  under ``benchmarks/results/``, archived versions), the checks that protect the committed results, and
  reading and writing a suite folder's results (``result.json``, ``results.csv``, ``aggregate.json``);
* :mod:`sb3_ve.benchmark.provenance`: commit, machine and versions of a run, ``meta.json``'s invocations;
* :mod:`sb3_ve.benchmark.status`: which runs of a suite a folder holds, and the cost of the others (``--status``);
* :mod:`sb3_ve.benchmark.execution`: one run, the matrix on local processes or Ray tasks with resuming,
  rebuilding a folder's derived files (``--rebuild``);
* :mod:`sb3_ve.benchmark.__main__`: the command line, ``python -m sb3_ve.benchmark``.

The names below are importable from :mod:`sb3_ve.benchmark` itself. The guide's "Benchmarks" page describes a
suite folder's files, the committed results and how to add runs.
"""

from __future__ import annotations

from collections.abc import Sequence

from sb3_ve.benchmark.aggregation import aggregate, at_steps, time_to_solve_ratio
from sb3_ve.benchmark.execution import BACKENDS, execute_run, rebuild_suite, run_suite, train_command
from sb3_ve.benchmark.matrix import RunSpec, build_matrix
from sb3_ve.benchmark.metrics import (
    N_BOOTSTRAP,
    bootstrap_ci,
    censored_median,
    ratio_of_medians,
    seed_curves,
    time_to_solve,
)
from sb3_ve.benchmark.plotting import plot_subgoal_error, plot_suite
from sb3_ve.benchmark.provenance import git_info, machine_info, result_file_header, versions
from sb3_ve.benchmark.report import (
    RESULTS_BEGIN,
    RESULTS_END,
    find_aggregates,
    format_cell,
    format_ratio,
    format_status,
    format_table,
    format_time_cell,
    load_aggregate,
    update_marked_section,
)
from sb3_ve.benchmark.status import suite_status
from sb3_ve.benchmark.store import (
    ARCHIVE,
    DEFAULT_OUT,
    RESULTS_DIR,
    check_finished_run,
    find_results_dir,
    is_committed_folder,
    read_results,
    suite_folder,
)
from sb3_ve.benchmark.suites import (
    CPU_SCALE,
    HARDEST_SOLVED,
    HYPERPARAMS_DIR,
    METHODS,
    SOLVE_THRESHOLDS,
    SUITES,
    Method,
    StopRule,
    Suite,
    env_slug,
    get_suite,
    load_hyperparams,
    merge,
)


def main(argv: Sequence[str] | None = None) -> None:
    """
    The command line (:func:`sb3_ve.benchmark.__main__.main`).

    :param argv: command line without the program name (default: ``sys.argv[1:]``)
    """
    from sb3_ve.benchmark.__main__ import main as _main

    _main(argv)


__all__ = [
    "ARCHIVE",
    "BACKENDS",
    "CPU_SCALE",
    "DEFAULT_OUT",
    "HARDEST_SOLVED",
    "HYPERPARAMS_DIR",
    "METHODS",
    "N_BOOTSTRAP",
    "RESULTS_BEGIN",
    "RESULTS_DIR",
    "RESULTS_END",
    "SOLVE_THRESHOLDS",
    "SUITES",
    "Method",
    "RunSpec",
    "StopRule",
    "Suite",
    "aggregate",
    "at_steps",
    "bootstrap_ci",
    "build_matrix",
    "censored_median",
    "check_finished_run",
    "env_slug",
    "execute_run",
    "find_aggregates",
    "find_results_dir",
    "format_cell",
    "format_ratio",
    "format_status",
    "format_table",
    "format_time_cell",
    "get_suite",
    "git_info",
    "is_committed_folder",
    "load_aggregate",
    "load_hyperparams",
    "machine_info",
    "main",
    "merge",
    "plot_subgoal_error",
    "plot_suite",
    "ratio_of_medians",
    "read_results",
    "rebuild_suite",
    "result_file_header",
    "run_suite",
    "seed_curves",
    "suite_folder",
    "suite_status",
    "time_to_solve",
    "time_to_solve_ratio",
    "train_command",
    "update_marked_section",
    "versions",
]
