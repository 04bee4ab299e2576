"""
Train with RL Zoo's own training loop (``rl_zoo3.train``), with VESAC registered and goal evaluation.

Usage (every ``rl_zoo3.train`` option works; the options below are sb3-ve's)::

    python -m sb3_ve.train --algo vesac --env sb3_ve/PointMaze-U-v0 -n 20000 --seed 0
    python -m sb3_ve.train --algo sac --env sb3_ve/PointMaze-U-v0 -n 20000    # SAC + HerReplayBuffer baseline
    python -m sb3_ve.train --algo vesac --env sb3_ve/PointMaze-U-v0 \\
        --hyperparams batch_size:128 learning_starts:500 --goal-eval-freq 2000 --save-replay-buffer

Defaults that differ from ``rl_zoo3.train`` (each is used only when the option is not given):

* ``--algo vesac --env sb3_ve/PointMaze-U-v0``;
* ``--conf-file sb3_ve/hyperparams/<algo>.yml`` when sb3-ve ships one (``vesac.yml``, ``sac.yml``, ``ris.yml``,
  ``gcsl.yml``);
* ``--num-threads 1`` (one torch thread: faster and steadier on small CPU machines);
* ``--progress`` (SB3's progress bar; ``--no-progress-bar`` turns it off), so RL Zoo's ``-P/--progress``
  is not needed (``--help`` says so beside it, and beside the other options listed here);
* ``--eval-freq -1``: RL Zoo's mean-reward ``EvalCallback`` is off; the goal evaluation below replaces it.

Before anything is created, the hyperparameter names are checked against the algorithm's constructor
and RL Zoo's own keys (:func:`~sb3_ve.zoo_checks.check_hyperparameters`): a wrong name stops the
command with exit code 2, the nearest valid names and where the name came from. A set-up that fails
later removes the run folder it created (:func:`~sb3_ve.zoo_checks.removed_on_failure`).

Everything goes into RL Zoo's run directory ``<log-folder>/<algo>/<env>_<id>/``: the model
(``<env>.zip``), ``<env>/config.yml``, ``args.yml`` and ``command.txt``, the VecNormalize statistics
(``<env>/vecnormalize.pkl``) if any, ``replay_buffer.pkl`` with ``--save-replay-buffer``, RL Zoo's
``monitor.csv``, SB3's ``progress.csv`` and tensorboard event files, and ``evaluations.csv`` of the
goal evaluation (:class:`~sb3_ve.callbacks.GoalEvalCallback`).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import sys
from collections.abc import Sequence

from sb3_ve.callbacks import DEFAULT_EVAL_EPISODES
from sb3_ve.utils import extra_install_hint

with extra_install_hint("sb3_ve.train (python -m sb3_ve.train)"):  # rl_zoo3: the zoo extra
    from sb3_ve.zoo import (
        GoalEvalConfig,
        default_hyperparams_file,
        patched_zoo,
        register_zoo,
        swapped_argv,
        with_defaults,
    )
    from sb3_ve.zoo_checks import HyperparameterError

DEFAULT_ALGO = "vesac"
DEFAULT_ENV = "sb3_ve/PointMaze-U-v0"
#: rl_zoo3.train options whose default sb3_ve.train changes, and the note ``--help`` adds under RL Zoo's text
ZOO_DEFAULT_NOTES: dict[str, str] = {
    "--algo": f"[sb3_ve.train: default {DEFAULT_ALGO}]",
    "--env": f"[sb3_ve.train: default {DEFAULT_ENV}]",
    "--num-threads": "[sb3_ve.train: default 1, one torch thread]",
    "--eval-freq": "[sb3_ve.train: default -1; the goal evaluation (--goal-eval-*) replaces RL Zoo's]",
    "--conf-file": "[sb3_ve.train: default sb3_ve/hyperparams/<algo>.yml where sb3-ve ships one (vesac, sac, ris, gcsl)]",
    "--progress": "[sb3_ve.train: on by default, no need to pass it; --no-progress-bar turns it off]",
}


def build_parser() -> argparse.ArgumentParser:
    """The options sb3-ve adds to ``rl_zoo3.train``'s (the rest of the command line goes to RL Zoo)."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_ve.train",
        description="sb3-ve options (all other options are rl_zoo3.train's, listed below).",
        add_help=False,
    )
    group = parser.add_argument_group("goal evaluation (paper §5.1)")
    group.add_argument(
        "--goal-eval-freq", type=int, default=5_000, help="evaluate every this many env steps (<= 0: off; paper: 5000)"
    )
    group.add_argument(
        "--goal-eval-episodes", type=int, default=DEFAULT_EVAL_EPISODES["random"], help="random-task episodes (paper: 100)"
    )
    group.add_argument(
        "--goal-eval-hardest-episodes",
        type=int,
        default=DEFAULT_EVAL_EPISODES["hardest"],
        help="hardest-task episodes, maze envs (paper: 10)",
    )
    group.add_argument(
        "--goal-eval-cross-side-episodes",
        type=int,
        default=DEFAULT_EVAL_EPISODES["cross_side"],
        help="cross-side episodes, constrained U-maze envs",
    )
    group.add_argument("--goal-eval-seed", type=int, default=10_000, help="reset seed of the first evaluation episode")
    group.add_argument(
        "--goal-eval-stop-metric",
        default=None,
        help="stop training once this success column (e.g. success_hardest) has been >= --goal-eval-stop-threshold "
        "for --goal-eval-stop-evaluations evaluations in a row (default: never stop early)",
    )
    group.add_argument("--goal-eval-stop-threshold", type=float, default=0.8, help="see --goal-eval-stop-metric")
    group.add_argument("--goal-eval-stop-evaluations", type=int, default=2, help="see --goal-eval-stop-metric")
    parser.add_argument("--no-progress-bar", action="store_true", help="do not show SB3's progress bar")
    return parser


def zoo_arguments(argv: Sequence[str], progress_bar: bool = True) -> list[str]:
    """
    Complete a ``rl_zoo3.train`` command line with sb3-ve's defaults (see the module docstring).

    :param argv: RL Zoo's arguments (without the program name and without sb3-ve's options)
    :param progress_bar: add ``--progress`` unless given
    :return: the arguments ``rl_zoo3.train`` runs with
    """
    algo_parser = argparse.ArgumentParser(add_help=False)
    algo_parser.add_argument("--algo", default=DEFAULT_ALGO)
    algo = algo_parser.parse_known_args(list(argv))[0].algo
    defaults: list[tuple[Sequence[str], Sequence[str]]] = [
        (("--algo",), ("--algo", DEFAULT_ALGO)),
        (("--env",), ("--env", DEFAULT_ENV)),
        (("--num-threads",), ("--num-threads", "1")),
        (("--eval-freq",), ("--eval-freq", "-1")),
    ]
    conf = default_hyperparams_file(algo)
    if conf is not None:
        defaults.append((("-conf", "--conf-file"), ("--conf-file", conf)))
    if progress_bar:
        defaults.append((("-P", "--progress"), ("--progress",)))
    return with_defaults(argv, defaults)


def annotate_zoo_help(text: str, notes: dict[str, str] | None = None) -> str:
    """
    Add sb3-ve's defaults to ``rl_zoo3.train``'s help text.

    :param text: RL Zoo's ``--help`` output
    :param notes: option -> note, inserted as a line at the end of that option's entry (default :data:`ZOO_DEFAULT_NOTES`)
    :return: the annotated text
    """
    notes = ZOO_DEFAULT_NOTES if notes is None else notes
    lines = text.splitlines()
    out: list[str] = []
    pending: str | None = None
    indent = " " * 24
    for line in lines:
        entry = re.match(r"^  (-\S+)", line)
        if pending is not None and (entry is not None or not line.startswith(indent)):
            out.append(indent + pending)  # the previous option's entry ended
            pending = None
        if entry is not None:
            names = re.findall(r"(?:^|, )(-{1,2}[\w-]+)", line.strip().split("  ")[0])
            pending = next((notes[name] for name in names if name in notes), None)
        out.append(line)
    if pending is not None:
        out.append(indent + pending)
    return "\n".join(out) + ("\n" if text.endswith("\n") else "")


def main(argv: Sequence[str] | None = None) -> None:
    """
    Run ``rl_zoo3.train`` with sb3-ve registered (see the module docstring).

    :param argv: command line without the program name (default: ``sys.argv[1:]``)
    """
    with extra_install_hint("python -m sb3_ve.train"):
        import rl_zoo3.train

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if "-h" in argv or "--help" in argv:
        parser.print_help()
        print()
        zoo_help = io.StringIO()
        register_zoo()  # RL Zoo builds --algo's choices from its algorithm table: vesac, ris and gcsl among them
        with contextlib.redirect_stdout(zoo_help), swapped_argv(["--help"], parser.prog):
            try:
                rl_zoo3.train.train()  # prints RL Zoo's help and exits
            except SystemExit:
                pass
        print(annotate_zoo_help(zoo_help.getvalue()), end="")
        raise SystemExit(0)
    ours, rest = parser.parse_known_args(argv)
    goal_eval = GoalEvalConfig(
        eval_freq=ours.goal_eval_freq,
        n_eval_episodes={
            "random": ours.goal_eval_episodes,
            "hardest": ours.goal_eval_hardest_episodes,
            "cross_side": ours.goal_eval_cross_side_episodes,
        },
        seed=ours.goal_eval_seed,
        stop_metric=ours.goal_eval_stop_metric,
        stop_threshold=ours.goal_eval_stop_threshold,
        stop_evaluations=ours.goal_eval_stop_evaluations,
    )
    for task, n in goal_eval.n_eval_episodes.items():
        if n < 1:
            parser.error(f"--goal-eval-*-episodes must be >= 1, got {n} for {task!r}")
    with patched_zoo(goal_eval), swapped_argv(zoo_arguments(rest, progress_bar=not ours.no_progress_bar), parser.prog):
        try:
            rl_zoo3.train.train()
        except HyperparameterError as error:  # raised before the run folder exists: a usage error, no traceback
            print(f"{parser.prog}: error: {error}", file=sys.stderr)
            raise SystemExit(2) from None


if __name__ == "__main__":
    main()
