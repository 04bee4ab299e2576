"""
Replay the first evaluations of committed benchmark runs and check that every number matches.

Runs are deterministic given their seed, settings, package versions and machine, so code that only moves (a
refactor) must reproduce a run's evaluations to the last digit. Each case below is retrained from its suite's *current*
definition (methods, hyperparameter files, suite overrides), for the first evaluations only, in a temporary folder,
and its evaluation rows are compared, every column but the seconds (``time_elapsed``, ``train_time_s``), exactly:

* by default with the committed run's ``evaluations.csv``. This holds only on a machine whose floating-point kernels
  round as the committed runs' machine did: on another CPU the same packages can round the flow's and the networks'
  float32 sums differently in the last bit, and training amplifies that (see the docs' benchmarks page);
* with ``--against FILE``, with evaluations that ``--record FILE`` wrote on this machine before the change. This is
  the check of a refactor: record on the old code, replay on the new.

Usage (repository root, one torch thread per run)::

    python benchmarks/replay_check.py                          # every case, two at a time, against the committed runs
    python benchmarks/replay_check.py --record before.json     # on the old code: write this machine's evaluations
    python benchmarks/replay_check.py --against before.json    # on the new code: compare with them
    python benchmarks/replay_check.py --jobs 1 --cases pointmaze/U/ve/0

Exit status 0 when every case matches (or, with ``--record``, when every replay ran), 1 otherwise; for a differing
case the first differing row of each column is printed, with the largest relative difference.
The committed results are only read.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
#: columns that hold seconds: machine- and load-dependent, never compared
TIME_COLUMNS = ("time_elapsed", "train_time_s")
MAZE_IDS = {"U": "sb3_ve/PointMaze-U-v0", "U-Constrained": "sb3_ve/PointMaze-U-Constrained-v0"}


@dataclass(frozen=True)
class Case:
    """
    A committed run and how far to replay it.

    :param suite: suite name (its committed folder is ``benchmarks/results/<suite>``)
    :param maze: key of :data:`MAZE_IDS`
    :param method: method name
    :param seed: seed
    :param steps: env steps to replay (the evaluations up to it are compared)
    """

    suite: str
    maze: str
    method: str
    seed: int
    steps: int

    @property
    def name(self) -> str:
        return f"{self.suite}/{self.maze}/{self.method}/{self.seed}"


#: one run per algorithm and buffer path: VESAC (planner, curriculum, imitation), SAC + HerReplayBuffer, VESAC with
#: oracle subgoals, RIS, GCSL, and VESAC on the constrained stitching maze
CASES = (
    Case("pointmaze", "U", "ve", 0, 10_000),
    Case("pointmaze", "U", "sac_her", 0, 10_000),
    Case("pointmaze", "U", "ve_oracle", 0, 5_000),
    Case("pointmaze", "U", "ris", 0, 5_000),
    Case("pointmaze", "U", "gcsl", 0, 10_000),
    Case("stitch-u", "U-Constrained", "ve", 0, 5_000),
)


def committed_evaluations(case: Case) -> dict[str, list[float]]:
    """The committed run's evaluation columns (``benchmarks/results/<suite>/runs/...``)."""
    from sb3_ve.benchmark.suites import env_slug
    from sb3_ve.callbacks import read_evaluations

    folder = RESULTS / case.suite / "runs" / env_slug(MAZE_IDS[case.maze]) / case.method / f"seed_{case.seed}"
    files = sorted(folder.glob("zoo/*/*/evaluations.csv"))
    if len(files) != 1:
        raise FileNotFoundError(f"{case.name}: expected one committed evaluations.csv under {folder}, found {files}.")
    return {key: list(values) for key, values in read_evaluations(files[0]).items()}


def replay(case: Case, folder: Path) -> dict[str, list[float]]:
    """Retrain ``case`` from its suite's current definition for ``case.steps`` steps; its evaluation columns."""
    from sb3_ve.benchmark.execution import execute_run
    from sb3_ve.benchmark.matrix import build_matrix
    from sb3_ve.benchmark.suites import get_suite
    from sb3_ve.callbacks import read_evaluations

    (spec,) = build_matrix(
        get_suite(case.suite), methods=[case.method], envs=[MAZE_IDS[case.maze]], seeds=[case.seed], timesteps=case.steps
    )
    result = execute_run(spec, folder)
    return {key: list(values) for key, values in read_evaluations(folder / result["run_dir"]).items()}


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def compare(case: Case, replayed: dict[str, list[float]], committed: dict[str, list[float]]) -> list[str]:
    """Differences between the replayed rows and the committed rows at the same steps (empty: they match)."""
    steps = replayed["timesteps"]
    if len(steps) == 0:
        return [f"{case.name}: the replay wrote no evaluation"]
    committed_steps = committed["timesteps"][: len(steps)]
    if steps != committed_steps:
        return [f"{case.name}: evaluated at steps {steps}, committed at {committed_steps}"]
    problems = []
    for key in sorted(set(replayed) | set(committed)):
        if key in TIME_COLUMNS:
            continue
        if key not in replayed or key not in committed:
            problems.append(f"{case.name}: column {key!r} only in the {'replay' if key in replayed else 'committed run'}")
            continue
        for row, (now, then) in enumerate(zip(replayed[key], committed[key], strict=False)):
            if not same(now, then):
                problems.append(f"{case.name}: {key} at {int(steps[row])} steps is {now!r}, committed {then!r}")
                break
    return problems


def largest_relative_difference(replayed: dict[str, list[float]], reference: dict[str, list[float]]) -> float:
    """The largest |a - b| / max(|b|, 1e-12) over the compared columns and rows (NaN pairs count as equal)."""
    largest = 0.0
    for key, values in replayed.items():
        if key in TIME_COLUMNS or key not in reference:
            continue
        for now, then in zip(values, reference[key], strict=False):
            if not same(now, then):
                largest = max(largest, abs(now - then) / max(abs(then), 1e-12))
    return largest


def check(case: Case, work: Path, reference: dict[str, list[float]] | None) -> tuple[list[str], dict[str, list[float]]]:
    """
    Replay one case and compare it.

    :param case: the case
    :param work: folder for the replay's run folder
    :param reference: the evaluations to match (None: the committed run's)
    :return: the problems (empty when it matches) and the replayed evaluations
    """
    try:
        replayed = replay(case, work / case.name.replace("/", "-"))
    except Exception as error:  # reported as the case's failure
        return [f"{case.name}: the replay failed: {error}"], {}
    reference = committed_evaluations(case) if reference is None else reference
    problems = compare(case, replayed, reference)
    if problems:
        problems.append(f"{case.name}: largest relative difference {largest_relative_difference(replayed, reference):.3g}")
    return problems, replayed


def read_record(path: Path) -> dict[str, dict[str, list[float]]]:
    """Evaluations written by ``--record`` (case name -> column -> values)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        message = f"replay check: cannot read the recorded evaluations {path} ({error}); write it with --record."
        raise SystemExit(message) from error
    if not isinstance(record, dict) or not isinstance(record.get("cases"), dict):
        raise SystemExit(f"replay check: {path} is not a file written by --record (no 'cases' mapping).")
    return record["cases"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", help="case names (suite/maze/method/seed); default: all of them")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    target = parser.add_mutually_exclusive_group()
    target.add_argument("--record", type=Path, help="write the replayed evaluations to this JSON file (no comparison)")
    target.add_argument("--against", type=Path, help="compare with evaluations written by --record (default: committed)")
    args = parser.parse_args(argv)
    if args.record is not None and args.record.exists():
        parser.error(f"{args.record} exists: --record never overwrites a file; remove it or pick another name")
    by_name = {case.name: case for case in CASES}
    unknown = sorted(set(args.cases or ()) - set(by_name))
    if unknown:
        parser.error(f"unknown case(s) {unknown}; the cases are {sorted(by_name)}")
    cases = [by_name[name] for name in args.cases] if args.cases else list(CASES)
    recorded = read_record(args.against) if args.against is not None else None
    missing = [case.name for case in cases if recorded is not None and case.name not in recorded]
    if missing:
        parser.error(f"{args.against} has no evaluations of {missing}; record them with --record")

    def run(case: Case) -> tuple[Case, list[str], dict[str, list[float]]]:
        reference = None if recorded is None else recorded[case.name]
        return (case, *check(case, Path(work), reference))

    with tempfile.TemporaryDirectory(prefix="sb3-ve-replay-") as work, ThreadPoolExecutor(max(1, args.jobs)) as pool:
        outcomes = list(pool.map(run, cases))
    if args.record is not None:
        failed = [case.name for case, _, replayed in outcomes if not replayed]
        cases_out = {case.name: replayed for case, _, replayed in outcomes if replayed}
        args.record.write_text(json.dumps({"steps": {c.name: c.steps for c in cases}, "cases": cases_out}, indent=1))
        print(f"replay check: recorded {len(cases_out)} of {len(cases)} cases in {args.record}")
        for name in failed:
            print(f"    {name}: the replay failed (see above)")
        return 1 if failed else 0
    failed_count = 0
    for case, problems, _ in outcomes:
        print(f"{'match' if not problems else 'DIFFERS'}  {case.name} (first {case.steps} steps)")
        for problem in problems:
            print(f"    {problem}")
        failed_count += bool(problems)
    source = f"the evaluations in {args.against}" if args.against is not None else "the committed evaluations"
    print(f"replay check: {len(cases) - failed_count} of {len(cases)} cases match {source}")
    return 1 if failed_count else 0


if __name__ == "__main__":
    sys.exit(main())
