"""
Command line of the benchmark runner: ``python -m sb3_ve.benchmark`` (console script ``sb3-ve-benchmark``).

Usage::

    python -m sb3_ve.benchmark --list                             # suites (matrix, budgets, stop rules) and methods
    python -m sb3_ve.benchmark --suite pointmaze --timesteps 5000 # an experiment: logs/benchmarks/pointmaze/
    python -m sb3_ve.benchmark --suite pointmaze --save-results   # the committed suite: benchmarks/results/pointmaze/
    python -m sb3_ve.benchmark --suite pointmaze --save-results --envs sb3_ve/PointMaze-U-v0 --seeds 0 1   # part of it
    python -m sb3_ve.benchmark --suite stitch-u --save-results --backend ray --ray-address auto
    python -m sb3_ve.benchmark --rebuild pointmaze --save-results # results.csv, aggregate.json, plots from the committed runs
    python -m sb3_ve.benchmark --status pointmaze --save-results  # committed and missing runs, the cost of the rest
    python -m sb3_ve.benchmark --table                            # Markdown tables of the committed (and archived) suites
    python -m sb3_ve.benchmark --table --results-dir ~/sb3-ve/benchmarks/results   # ... of another checkout
    python -m sb3_ve.benchmark --table --out logs/benchmarks      # ... of your experiments
    python -m sb3_ve.benchmark --table --update-readme README.md  # ... also written into the README's results section

Experiments (any ``--timesteps``, ``--seeds``, ``--out``) never write into ``benchmarks/results/``;
``--save-results`` adds runs to the committed suite, at the suite's own budgets only.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sb3_ve.utils import check_extra_modules

#: modules of the ``zoo`` extra the benchmark needs
REQUIRED_MODULES = ("yaml", "rl_zoo3", "matplotlib")


def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of ``python -m sb3_ve.benchmark``."""
    from sb3_ve.benchmark.execution import BACKENDS
    from sb3_ve.benchmark.report import RESULTS_BEGIN, RESULTS_END
    from sb3_ve.benchmark.store import DEFAULT_OUT, RESULTS_DIR
    from sb3_ve.benchmark.suites import METHODS, SUITES

    parser = argparse.ArgumentParser(
        prog="python -m sb3_ve.benchmark", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--suite", choices=sorted(SUITES), help="run (or resume) this suite")
    action.add_argument(
        "--rebuild",
        choices=sorted(SUITES),
        metavar="SUITE",
        help="rerun nothing: regenerate results.csv, aggregate.json, the plots and meta.json's run list of this suite's "
        "folder from its finished runs' small files (with --save-results: the committed folder)",
    )
    action.add_argument(
        "--table",
        nargs="*",
        metavar="AGGREGATE_JSON",
        help=f"print Markdown tables of these aggregate.json files (default: the suites under --results-dir, "
        f"{RESULTS_DIR}, and their archived versions; or under --out when it is given)",
    )
    action.add_argument(
        "--status",
        choices=sorted(SUITES),
        metavar="SUITE",
        help="run nothing: which runs of this suite's matrix are finished and which are missing, with the cost of the "
        "missing ones estimated from the finished runs (with --save-results: the committed folder)",
    )
    action.add_argument("--list", action="store_true", help="list the suites and methods")
    parser.add_argument("--out", default=None, help=f"folder of experiments (default: {DEFAULT_OUT}, ignored by git)")
    parser.add_argument(
        "--save-results",
        action="store_true",
        help="run in (and resume from) the committed suite folder <--results-dir>/<suite>/: only the suite's own "
        "matrix at its own budgets (subsets of its envs, methods, seeds are fine)",
    )
    parser.add_argument(
        "--results-dir",
        default=RESULTS_DIR,
        help=f"root of the committed results (default: {RESULTS_DIR}; --table and --status read the one of this "
        "package's checkout when the working directory has none)",
    )
    parser.add_argument("--jobs", type=int, default=None, help="parallel runs (default: number of cores)")
    parser.add_argument("--methods", nargs="+", default=None, help=f"subset of methods ({', '.join(METHODS)})")
    parser.add_argument("--envs", nargs="+", default=None, help="subset of env ids")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="seeds (default: the suite's)")
    parser.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="training steps of every run (default: the suite's budgets; with --save-results only those)",
    )
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes (default) or Ray tasks")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the plots")
    parser.add_argument("--table-out", default=None, help="also write the --table output to this file")
    parser.add_argument(
        "--ratio",
        nargs=2,
        action="append",
        metavar=("METHOD", "BASELINE"),
        default=None,
        help="--table: a time-to-solve ratio column METHOD / BASELINE (repeatable; default: each suite's, "
        "e.g. ve / sac_her, ve / ris, ve / gcsl)",
    )
    parser.add_argument("--no-archive", action="store_true", help="--table: leave out the archived suite versions")
    parser.add_argument(
        "--update-readme",
        default=None,
        metavar="FILE",
        help=f"also replace the section between {RESULTS_BEGIN} and {RESULTS_END} of FILE with the --table output",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """
    Entry point of ``python -m sb3_ve.benchmark``.

    :param argv: command line without the program name (default: ``sys.argv[1:]``)
    """
    try:
        check_extra_modules("python -m sb3_ve.benchmark", REQUIRED_MODULES)
    except ModuleNotFoundError as error:
        sys.stderr.write(f"python -m sb3_ve.benchmark: error: {error}\n")
        raise SystemExit(1) from None
    from sb3_ve.benchmark.execution import rebuild_suite, run_suite
    from sb3_ve.benchmark.report import find_aggregates, format_status, format_table, load_aggregate, update_marked_section
    from sb3_ve.benchmark.status import suite_status
    from sb3_ve.benchmark.store import DEFAULT_OUT, RESULTS_DIR, find_results_dir
    from sb3_ve.benchmark.suites import METHODS, SUITES, describe_suite

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        for suite in SUITES.values():
            print(describe_suite(suite))
        for method in METHODS.values():
            print(f"method {method.name} ({method.algo}): {method.description}")
        return
    if args.table is not None:
        files = [Path(p) for p in args.table]
        if not files:
            try:
                root = Path(args.out) if args.out is not None else find_results_dir(args.results_dir)
            except FileNotFoundError as error:
                parser.exit(1, f"{parser.prog}: error: {error}\n")
            files = find_aggregates(root, archived=not args.no_archive)
            if not files:
                where = "--out" if args.out is not None else "--results-dir"
                parser.exit(
                    1,
                    f"{parser.prog}: error: no aggregate.json under {root.resolve()} (<suite>/aggregate.json"
                    f"{'' if args.no_archive else ', archive/<suite>-v<version>/aggregate.json'}): point {where} at a "
                    "folder of suite folders, or pass the aggregate.json files.\n",
                )
        try:
            text = format_table([load_aggregate(path) for path in files], ratios=args.ratio)
        except ValueError as error:
            parser.exit(1, f"{parser.prog}: error: {error}\n")
        print(text)
        if args.table_out:
            Path(args.table_out).write_text(text)
        if args.update_readme:
            update_marked_section(args.update_readme, text)
        return
    out = args.out if args.out is not None else DEFAULT_OUT
    if args.save_results and args.out is not None:
        parser.error("--save-results writes into --results-dir; --out is for experiments: pass one of them")
    try:
        if args.status is not None:
            results_dir = args.results_dir
            if args.save_results and args.results_dir == RESULTS_DIR and not Path(RESULTS_DIR).is_dir():
                results_dir = find_results_dir(args.results_dir)  # the checkout's, from another working directory
            status = suite_status(args.status, out=out, save_results=args.save_results, results_dir=results_dir)
            print(format_status(status, jobs=args.jobs or 1))
            return
        if args.rebuild is not None:
            rebuild_suite(
                args.rebuild, out=out, save_results=args.save_results, results_dir=args.results_dir, plots=not args.no_plots
            )
            return
        run_suite(
            args.suite,
            out=out,
            jobs=args.jobs,
            methods=args.methods,
            envs=args.envs,
            seeds=args.seeds,
            timesteps=args.timesteps,
            backend=args.backend,
            ray_address=args.ray_address,
            plots=not args.no_plots,
            save_results=args.save_results,
            results_dir=args.results_dir,
        )
    except (ValueError, RuntimeError, FileNotFoundError) as error:
        parser.exit(1, f"{parser.prog}: error: {error}\n")


if __name__ == "__main__":
    main()
