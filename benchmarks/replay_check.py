"""
Replay the first evaluations of committed benchmark runs and check that every number matches.

Runs are deterministic given their seed and settings, so code that only moves (a refactor) must reproduce the
committed ``evaluations.csv`` of a run to the last digit. Each case below is retrained from its suite's *current*
definition (methods, hyperparameter files, suite overrides), for the first evaluations only, in a temporary folder,
and its evaluation rows are compared with the committed run's: every column but the seconds (``time_elapsed``,
``train_time_s``), exactly. The committed results are only read.

Usage (repository root, one torch thread per run)::

    python benchmarks/replay_check.py              # every case, two at a time
    python benchmarks/replay_check.py --jobs 1 --cases pointmaze/U/ve/0

Exit status 0 when every case matches, 1 otherwise (the first differing row is printed).
"""

from __future__ import annotations

import argparse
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
        for row, (now, then) in enumerate(zip(replayed[key], committed[key])):
            if not same(now, then):
                problems.append(f"{case.name}: {key} at {int(steps[row])} steps is {now!r}, committed {then!r}")
                break
    return problems


def check(case: Case, work: Path) -> list[str]:
    """Replay one case and compare it (the problems, empty when it matches)."""
    try:
        replayed = replay(case, work / case.name.replace("/", "-"))
    except Exception as error:
        return [f"{case.name}: the replay failed: {error}"]
    return compare(case, replayed, committed_evaluations(case))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", help="case names (suite/maze/method/seed); default: all of them")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    args = parser.parse_args(argv)
    by_name = {case.name: case for case in CASES}
    unknown = sorted(set(args.cases or ()) - set(by_name))
    if unknown:
        parser.error(f"unknown case(s) {unknown}; the cases are {sorted(by_name)}")
    cases = [by_name[name] for name in args.cases] if args.cases else list(CASES)
    with tempfile.TemporaryDirectory(prefix="sb3-ve-replay-") as work, ThreadPoolExecutor(max(1, args.jobs)) as pool:
        outcomes = list(pool.map(lambda case: (case, check(case, Path(work))), cases))
    failed = 0
    for case, problems in outcomes:
        print(f"{'match' if not problems else 'DIFFERS'}  {case.name} (first {case.steps} steps)")
        for problem in problems:
            print(f"    {problem}")
        failed += bool(problems)
    print(f"replay check: {len(cases) - failed} of {len(cases)} cases match the committed evaluations")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
