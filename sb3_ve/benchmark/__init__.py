"""
Benchmark runner: a method x env x seed matrix of ``python -m sb3_ve.train`` runs, with aggregation,
time to solve and plots.

Modules:

* :mod:`sb3_ve.benchmark.suites`: methods (:data:`~sb3_ve.benchmark.suites.METHODS`), suites
  (:data:`~sb3_ve.benchmark.suites.SUITES`) and their budgets;
* :mod:`sb3_ve.benchmark.runner`: one run, the matrix on local processes or Ray tasks, resuming, the
  folders (experiments vs committed results) and :func:`~sb3_ve.benchmark.runner.rebuild_suite`;
* :mod:`sb3_ve.benchmark.aggregation`: metrics over seeds: final values with bootstrap intervals,
  evaluations at given steps (a suite's ``report_steps``),
  time to solve with censoring, method / baseline ratios;
* :mod:`sb3_ve.benchmark.report`: Markdown tables, the README's generated section, the status table;
* :mod:`sb3_ve.benchmark.plotting`: learning curves with the time to solve, the subgoal error beside success;
* ``python -m sb3_ve.benchmark`` (:mod:`sb3_ve.benchmark.__main__`): the command line.

Each run is a separate process (``python -m sb3_ve.train``, one torch thread) with RL Zoo's loop, the
hyperparameter file entry of its method's algorithm (``sb3_ve/hyperparams/<algo>.yml``) plus the
method's and the suite's overrides, and the goal evaluation (:class:`~sb3_ve.callbacks.GoalEvalCallback`).

Methods (:data:`~sb3_ve.benchmark.suites.METHODS`): ``sac_her`` (SB3 SAC + HerReplayBuffer), ``ve``
(VESAC), ``ve_uniform`` (virtual goals without the curriculum, ``virtual_goal_selection="uniform"``),
``ve_no_imitation`` (``imitation_coef=0``: the VE buffer only), ``ve_oracle`` (imitating the maze's
oracle subgoals, paper Fig. 7), ``ris`` (RIS as a VESAC preset, ``ris.yml``), ``gcsl`` (GCSL,
``gcsl.yml``), and the planner's switches of the ``planner-*`` suites, each set back from VESAC's
default: ``ve_random_candidates``, ``ve_mean_baseline``, ``ve_softmax``, ``ve_laplace``,
``ve_hindsight``, ``ve_action_repeat4`` and ``ve_v01`` (sb3-ve 0.1's planner and costs), with
``sac_her_action_repeat4`` (SB3 SAC + HER on ``ve_action_repeat4``'s 4-step env) as the horizon switch's baseline,
``ve_trajectory_only`` (trajectory candidates without random buffer states, ``n_subgoal_candidates=0``:
a cheaper step, issue 12), and ``ve_tau02`` with ``sac_her_tau02`` (``tau=0.02``: the critic's distances
propagate 4x faster) and ``ve_critic_tau02`` (``tau=0.02`` for the critics only, ``prior_tau=5e-3``), with
``ve_oracle_critic_tau02`` (the same rates with the oracle's subgoals).

Suites (``pointmaze``, ``stitch-u``: version 3, the budgets of issue 13 with the point mazes' ``tau=0.02`` of the
hyperparameter files; ``antmaze-u``: version 2; ``planner-u``, ``planner-s``: version 1, which keep the paper's
``tau=5e-3``, :data:`~sb3_ve.benchmark.suites.PAPER_TAU_CPU_SCALE`, so that their ``tau`` cells are switches
against it), all at the "CPU scale" (:data:`~sb3_ve.benchmark.suites.CPU_SCALE`: batch 128 and
[128, 128] networks instead of the hyperparameter files' 256 and [256, 256]; paper: 2048), because
they train faster on a CPU (measured with sb3-ve 0.1's defaults on a 2-core VM, one torch thread
each: VESAC ~49 env steps/s there against ~22 at batch 256, SB3 SAC+HER ~131 and ~60):

* ``pointmaze``: point mass, xy goals. U: 40k steps, ``sac_her`` and ``ve`` x 5 seeds, ``ve_uniform``,
  ``ve_no_imitation``, ``ve_oracle``, ``ris`` and ``gcsl`` x 3, evaluation every 5k steps; S, W, Pi:
  150k steps, ``sac_her`` and ``ve`` x 3 seeds, evaluation every 10k steps, each run stopping early
  once its hardest-task success has been >= 0.8 for two evaluations
  (:data:`~sb3_ve.benchmark.suites.HARDEST_SOLVED`). 50 random-task and 10 hardest-task episodes per
  evaluation;
* ``stitch-u``: constrained point-mass U-maze (same-side training tasks, paper Fig. 8), all 7 methods
  (``sac_her``, ``ve``, ``ve_uniform``, ``ve_no_imitation``, ``ve_oracle``, ``ris``, ``gcsl``) x 3 seeds,
  40k steps, evaluation every 5k steps (a U-maze budget); cross-side, random and hardest-task
  success, 100 random, 10 hardest and 100 cross-side episodes;
* ``planner-u``: point-mass U, 20k steps, ``ve``, the 7 planner switches, ``ve_trajectory_only``, ``ve_tau02``,
  ``ve_critic_tau02``, ``ve_oracle``, ``ve_oracle_critic_tau02``, ``sac_her``, ``sac_her_action_repeat4`` and
  ``sac_her_tau02`` x 3 seeds, evaluation every 5k steps (50 random-task, 10 hardest-task episodes);
* ``planner-s``: point-mass S, 60k steps, ``ve``, ``ve_v01``, ``ve_tau02`` and ``sac_her_tau02`` x 3 seeds, evaluation
  every 10k steps;
* ``antmaze-u``: AntMaze U with full-state goals, ``ve`` and ``sac_her`` x 1 seed, 100k steps (v1's
  budgets; paper: 150k, 5 seeds); 50 random and 10 hardest episodes every 25k steps;
* ``smoke``: PointMaze U with 50-step episodes, tiny networks and batches, 400 steps, ``sac_her`` and
  ``ve`` x 2 seeds; for tests (well under a minute); never saved to the committed results.

Suites can give each env its own methods and each (env, method) its own seeds (``env_methods`` and
``method_seeds`` of :class:`~sb3_ve.benchmark.suites.Suite`); ``python -m sb3_ve.benchmark --list`` prints every matrix.
:mod:`sb3_ve.benchmark.suites` lists the suite versions.

Folders:

* experiments go to ``<out>/<suite>/`` (``--out``, default ``logs/benchmarks``, ignored by git);
* the committed results are ``benchmarks/results/<suite>/``, written only with ``--save-results``
  and only at the suite's own budgets; superseded versions are kept in
  ``benchmarks/results/archive/<suite>-v<version>/`` and labelled "archived" by the tables.

A suite folder holds:

* ``runs/<env>/<method>/seed_<seed>/``: the run's ``config.yml`` (its hyperparameters), ``train.log``,
  RL Zoo's run directory ``zoo/<algo>/<env>_1/`` (model, ``evaluations.csv``, ``early_stop.json``
  when it stopped early, ``progress.csv``, tensorboard logs, ``run.json``) and ``result.json``,
  written last (the final evaluation row, the timings, the run's settings, the git commit and the
  command that produced it): a run with a ``result.json`` is finished and is not run again; an
  unfinished one is deleted and rerun. In ``benchmarks/results/`` the small files of each run are
  committed, the heavy ones (models, replay buffers, tensorboard event files, ``progress.csv``,
  ``monitor.csv``) are ignored by ``.gitignore``;
* ``results.csv``: one row per finished run with its final evaluation;
* ``aggregate.json``: per env, method and metric the mean over seeds of the final evaluation with its
  95 % percentile-bootstrap interval, the runs stopped early, the time to solve (median over seeds
  with its interval, per success metric and threshold, in env steps and in training seconds without
  evaluation) and the time-to-solve ratios of the suite's ``ratios`` (:attr:`~sb3_ve.benchmark.suites.Suite.ratios`:
  VE / SAC + HER, and VE / RIS, VE / GCSL and VE / ``ve_oracle`` in ``pointmaze`` and ``stitch-u``, VE / ``ve_v01`` in the
  ``planner-*`` suites; :mod:`sb3_ve.benchmark.aggregation`);
* ``plots/<metric>.png``: learning curves with the time to solve next to them
  (:func:`~sb3_ve.benchmark.plotting.plot_suite`), and ``plots/subgoal_mse.png`` where VESAC runs log the
  planner's subgoal error to the oracle (beside success, :func:`~sb3_ve.benchmark.plotting.plot_subgoal_error`);
* ``meta.json``: every invocation that filled the folder (command, commit, runs launched), the
  settings, the package versions, and per run the commit and command that produced it.

``--status SUITE`` (:func:`~sb3_ve.benchmark.runner.suite_status`) lists, cell by cell, the finished seeds,
the ones still to run and their cost estimated from the finished runs; nothing is run.

``--rebuild SUITE`` regenerates ``results.csv``, ``aggregate.json``, the plots and ``meta.json``'s
run list from the runs' small files alone, so they can be rebuilt on a fresh clone.

Ray (``--backend ray``, ``pip install 'sb3-ve[ray]'``): each run is a Ray task of one CPU that trains in
a temporary folder of its worker and returns the folder as an archive, which the driver unpacks into
the same layout; so no shared file system is needed, but every node needs sb3-ve and its dependencies
installed (the same versions). ``--ray-address auto`` joins a running cluster; without an address a
local Ray instance with ``--jobs`` CPUs is started. Resuming works the same way (finished runs are
those with a ``result.json`` on the driver).
"""

from __future__ import annotations

from collections.abc import Sequence

from sb3_ve.benchmark.aggregation import (
    N_BOOTSTRAP,
    aggregate,
    at_steps,
    bootstrap_ci,
    censored_median,
    ratio_of_medians,
    time_to_solve,
    time_to_solve_ratio,
)
from sb3_ve.benchmark.plotting import plot_subgoal_error, plot_suite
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
from sb3_ve.benchmark.runner import (
    ARCHIVE,
    BACKENDS,
    DEFAULT_OUT,
    RESULTS_DIR,
    RunSpec,
    build_matrix,
    execute_run,
    is_committed_folder,
    read_results,
    rebuild_suite,
    run_suite,
    suite_folder,
    suite_status,
    train_command,
    versions,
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
    "env_slug",
    "execute_run",
    "find_aggregates",
    "format_cell",
    "format_ratio",
    "format_status",
    "format_table",
    "format_time_cell",
    "get_suite",
    "is_committed_folder",
    "load_aggregate",
    "load_hyperparams",
    "main",
    "merge",
    "plot_subgoal_error",
    "plot_suite",
    "ratio_of_medians",
    "read_results",
    "rebuild_suite",
    "run_suite",
    "suite_folder",
    "suite_status",
    "time_to_solve",
    "time_to_solve_ratio",
    "train_command",
    "update_marked_section",
    "versions",
]
