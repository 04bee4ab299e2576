"""
Committed benchmark results are evidence: experiments never write there, --save-results only at the
suite's own budgets; committed runs resume and rebuild on a fresh clone; early stop; install hints.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

from sb3_ve.benchmark import (
    DEFAULT_OUT,
    StopRule,
    build_matrix,
    format_status,
    format_table,
    get_suite,
    is_committed_folder,
    load_aggregate,
    main,
    rebuild_suite,
    run_suite,
    suite_folder,
    suite_status,
)

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "benchmarks" / "results"
U_MAZE = "sb3_ve/PointMaze-U-v0"
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _snapshot(folder: Path) -> dict[Path, int]:
    return {path: path.stat().st_mtime_ns for path in folder.rglob("*") if path.is_file()}


def test_experiments_never_write_into_committed_results(monkeypatch, capsys):
    """An experiment's command, with --out benchmarks/results or --save-results, is refused before anything is written."""
    monkeypatch.chdir(REPO)
    before = _snapshot(COMMITTED)
    had_pointmaze = (COMMITTED / "pointmaze").exists()  # committed once its runs are
    experiment = ["--suite", "pointmaze", "--envs", U_MAZE, "--methods", "sac_her", "--seeds", "0", "--timesteps", "500"]
    with pytest.raises(SystemExit) as exit_info:
        main([*experiment, "--out", "benchmarks/results"])
    assert exit_info.value.code == 1
    assert "holds committed benchmark results: a run without --save-results never writes there" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*experiment, "--save-results"])
    error = capsys.readouterr().err
    assert "--timesteps 500 differs from suite 'pointmaze''s budget (sb3_ve/PointMaze-U-v0 40,000)" in error
    assert "Drop --timesteps" in error and "drop --save-results" in error
    with pytest.raises(SystemExit):
        main(["--suite", "smoke", "--save-results"])
    assert "is not saved to the committed results" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--suite", "pointmaze", "--save-results", "--methods", "ve_uniform", "--envs", "sb3_ve/PointMaze-W-v0"])
    assert "not part of suite 'pointmaze'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--suite", "smoke", "--save-results", "--out", "somewhere"])
    assert "--out is for experiments" in capsys.readouterr().err
    with pytest.raises(ValueError, match="committed"):
        run_suite("smoke", out=COMMITTED / "archive")  # any folder under benchmarks/results
    with pytest.raises(ValueError, match="committed"):
        rebuild_suite("smoke", out=COMMITTED)
    assert _snapshot(COMMITTED) == before and (COMMITTED / "pointmaze").exists() == had_pointmaze
    # the default folder of experiments, from anywhere
    assert suite_folder(get_suite("pointmaze")) == (REPO / DEFAULT_OUT / "pointmaze").resolve()
    assert suite_folder(get_suite("pointmaze"), save_results=True) == (COMMITTED / "pointmaze").resolve()


@needs_git
def test_a_folder_tracked_by_git_is_committed(tmp_path):
    """Also outside benchmarks/results/: a suite folder holding tracked files is never written without --save-results."""
    folder = tmp_path / "repo" / "elsewhere" / "smoke"
    folder.mkdir(parents=True)
    (folder / "aggregate.json").write_text("{}")
    _git(tmp_path / "repo", "init", "-q")
    assert not is_committed_folder(folder)
    _git(tmp_path / "repo", "add", "-A")
    _git(tmp_path / "repo", "commit", "-qm", "results")
    assert is_committed_folder(folder)
    with pytest.raises(ValueError, match="holds committed benchmark results"):
        run_suite("smoke", out=folder.parent)


def test_save_refuses_another_suite_version(tmp_path):
    """A committed folder of an older suite version must be archived first; the message says how."""
    suite = dataclasses.replace(get_suite("smoke"), name="evidence", saveable=True, version=2)
    old = tmp_path / "results" / "evidence"
    old.mkdir(parents=True)
    (old / "aggregate.json").write_text(json.dumps({"suite": "evidence", "results": {}}))  # v1: no suite_version
    with pytest.raises(
        ValueError, match=r"version 1, the suite is now version 2: archive them first \(git mv .*evidence-v1\)"
    ):
        run_suite(suite, save_results=True, results_dir=tmp_path / "results")


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=test", "-c", "user.email=test@example.com", *args],
        cwd=cwd,
        check=True,
        capture_output=True,
        text=True,
    ).stdout


@needs_git
def test_fresh_clone_resumes_committed_runs_and_rebuilds(tmp_path, capsys):
    """
    A saved run (stopped early by its suite's rule) is committed with exactly its small files; a fresh
    clone counts it as finished, runs nothing, and rebuilds results.csv, aggregate.json and plots from it.
    """
    rule = StopRule("success_random", 0.0, 2)  # always met: the run stops at its 2nd evaluation (400 of 600 steps)
    suite = dataclasses.replace(
        get_suite("smoke"),
        name="evidence",
        saveable=True,
        methods=("sac_her",),
        seeds=(0,),
        timesteps={U_MAZE: 600},
        stop_when={U_MAZE: rule},
        version=3,
    )
    origin = tmp_path / "origin"
    (origin / "benchmarks" / "results").mkdir(parents=True)
    shutil.copy(REPO / ".gitignore", origin / ".gitignore")
    _git(origin, "init", "-q")
    with pytest.raises(ValueError, match="differs from suite 'evidence'"):
        run_suite(suite, save_results=True, results_dir=origin / "benchmarks" / "results", timesteps=500)
    summary = run_suite(suite, save_results=True, results_dir=origin / "benchmarks" / "results", jobs=1)
    assert summary["launched"] == 1
    suite_dir = origin / "benchmarks" / "results" / "evidence"
    run = suite_dir / "runs" / "sb3_ve-PointMaze-U-v0" / "sac_her" / "seed_0"
    result = json.loads((run / "result.json").read_text())
    assert result["stopped_early"] == {"metric": "success_random", "threshold": 0.0, "evaluations": 2, "timesteps": 400}
    assert result["final"]["timesteps"] == 400 and result["timesteps"] == 600
    assert summary["results"][U_MAZE]["sac_her"]["stopped_early"] == {"seeds": [0], "timesteps": [400], "n_seeds": 1}
    times = summary["time_to_solve"]["results"][U_MAZE]["sac_her"]["success_random"]
    assert times["0.5"]["per_seed"][0]["censored_at_steps"] == 400.0  # censored where it stopped, not at the budget
    assert "(stopped early 1/1)" in format_table([summary])
    # exactly the small files are committed
    _git(origin, "add", "-A")
    _git(origin, "commit", "-qm", "evidence")
    tracked = _git(origin, "ls-files").split()
    run_files = {Path(path).name for path in tracked if "/runs/" in path}
    assert run_files == {
        "result.json",
        "config.yml",
        "evaluations.csv",
        "early_stop.json",
        "run.json",
        "args.yml",
        "command.txt",
    }
    on_disk = {path.name for path in run.rglob("*") if path.is_file()}
    assert {"sb3_ve-PointMaze-U-v0.zip", "progress.csv", "train.log", "0.monitor.csv"} <= on_disk  # there, but ignored
    assert any(name.startswith("events.out.tfevents") for name in on_disk)

    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(origin), str(clone)], check=True)
    clone_dir = clone / "benchmarks" / "results" / "evidence"
    assert not list(clone_dir.rglob("*.zip")) and is_committed_folder(clone_dir)
    again = run_suite(suite, save_results=True, results_dir=clone / "benchmarks" / "results", jobs=1)
    assert again["launched"] == 0 and "1 runs, 1 finished, 0 to run" in capsys.readouterr().out
    assert again["results"] == summary["results"] and again["time_to_solve"] == summary["time_to_solve"]
    for name in ("aggregate.json", "results.csv"):
        (clone_dir / name).unlink()
    shutil.rmtree(clone_dir / "plots")
    rebuilt = rebuild_suite(suite, save_results=True, results_dir=clone / "benchmarks" / "results")
    assert rebuilt["results"] == summary["results"] and rebuilt["ratios"] == summary["ratios"]
    assert load_aggregate(clone_dir / "aggregate.json")["time_to_solve"] == summary["time_to_solve"]
    assert (clone_dir / "results.csv").is_file() and (clone_dir / "plots" / "success_random.png").stat().st_size > 1000
    meta = json.loads((clone_dir / "meta.json").read_text())
    assert meta["runs"]["runs/sb3_ve-PointMaze-U-v0/sac_her/seed_0"]["commit"] == result["git"]["commit"]
    assert [entry.get("action", "run") for entry in meta["invocations"]] == ["run", "run", "rebuild"]
    with pytest.raises(ValueError, match="holds committed benchmark results"):
        run_suite(suite, out=clone / "benchmarks" / "results")  # an experiment on the clone's committed folder


def test_missing_zoo_extra_gives_the_install_hint():
    """Without pyyaml (pip install -e . without extras) --help names the missing module and the fix, no traceback."""
    code = (
        "import runpy, sys; sys.modules['yaml'] = None; sys.argv = ['sb3_ve.benchmark', '--help']; "
        "runpy.run_module('sb3_ve.benchmark', run_name='__main__', alter_sys=True)"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO, check=False)
    assert process.returncode == 1, process.stderr
    assert "python -m sb3_ve.benchmark needs the Python module 'yaml' (package pyyaml)" in process.stderr
    assert 'pip install "sb3-ve[zoo]"' in process.stderr and "Traceback" not in process.stderr
    with pytest.raises(SystemExit) as exit_info:  # with the extra installed, --help works
        main(["--help"])
    assert exit_info.value.code == 0


def test_table_finds_the_committed_results_from_another_folder(tmp_path):
    """
    --table run outside the repository root reads the checkout's committed results (the same tables as from the
    root); where there are none it names the folders it looked in and --results-dir.
    """
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    command = [sys.executable, "-m", "sb3_ve.benchmark", "--table", "--no-archive"]
    at_root = subprocess.run(command, capture_output=True, text=True, env=env, cwd=REPO, check=True).stdout
    elsewhere = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path, check=False)
    assert elsewhere.returncode == 0, elsewhere.stderr
    assert elsewhere.stdout == at_root and "### pointmaze (suite v" in at_root
    missing = tmp_path / "no-results"
    process = subprocess.run(
        [*command, "--results-dir", str(missing)], capture_output=True, text=True, env=env, cwd=tmp_path, check=False
    )
    assert process.returncode == 1 and "Traceback" not in process.stderr
    assert str(missing) in process.stderr and "--results-dir" in process.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    process = subprocess.run(
        [*command, "--results-dir", str(empty)], capture_output=True, text=True, env=env, cwd=tmp_path, check=False
    )
    assert process.returncode == 1 and f"no aggregate.json under {empty}" in process.stderr
    assert "--results-dir" in process.stderr


def _fake_finished_run(suite_dir: Path, spec, wall_time_s: float, commit: str, **spec_changes) -> None:
    """A run folder with the result.json the runner writes (no training)."""
    folder = suite_dir / spec.key
    folder.mkdir(parents=True)
    made = {**dataclasses.asdict(spec), **spec_changes}
    result = {
        "spec": made,
        "timesteps": made["timesteps"],
        "suite_version": spec.suite_version,
        "final": {"timesteps": float(spec.timesteps)},
        "wall_time_s": wall_time_s,
        "git": {"commit": commit},
    }
    (folder / "result.json").write_text(json.dumps(result))


def test_status_lists_finished_and_missing_runs_with_their_cost(tmp_path, capsys):
    """--status: per cell the finished seeds, those to run (also those made with other settings), their estimated cost."""
    suite = dataclasses.replace(get_suite("smoke"), name="status", seeds=(0, 1, 2))
    specs = {(spec.method, spec.seed): spec for spec in build_matrix(suite)}
    suite_dir = tmp_path / "status"
    _fake_finished_run(suite_dir, specs["sac_her", 0], 100.0, "a" * 40)
    _fake_finished_run(suite_dir, specs["sac_her", 1], 300.0, "b" * 40)
    _fake_finished_run(suite_dir, specs["sac_her", 2], 50.0, "b" * 40, timesteps=999)  # other settings: not resumed
    status = suite_status(suite, out=tmp_path)
    sac, ve = status["cells"]
    assert (sac["method"], sac["finished"], sac["missing"], sac["other_settings"]) == ("sac_her", [0, 1], [], [2])
    assert sac["commits"] == ["a" * 40, "b" * 40] and sac["estimated_from"] == "cell"
    assert sac["missing_s"] == pytest.approx(200.0)  # the median of 100 s and 300 s, for one run
    assert ve["finished"] == [] and ve["missing"] == [0, 1, 2] and ve["missing_s"] is None  # no vesac run to go by
    empty = format_status(suite_status(suite, out=tmp_path / "nothing"))
    assert "0 of 6 runs finished, 6 to run, none of them estimated (no finished run in the folder to go by)." in empty
    _fake_finished_run(suite_dir, specs["ve", 0], 400.0, "c" * 40)
    ve = suite_status(suite, out=tmp_path)["cells"][1]
    assert ve["estimated_from"] == "cell" and ve["missing_s"] == pytest.approx(800.0)

    text = format_status(suite_status(suite, out=tmp_path), jobs=2)
    assert text.startswith(f"Suite status (v{suite.version}) in {suite_dir.resolve()}: 3 of 6 runs finished, 3 to run")
    assert "about 0.3 h of runs (0.1 h with 2 jobs)" in text
    assert "| PointMaze-U-v0 | sac_her | 400 | 0 1 | -; made with other settings (delete to rerun): 2 | 200 s |" in text
    assert "| PointMaze-U-v0 | ve | 400 | 0 | 1 2 | 400 s | 0.2 h (cell) | ccccccc |" in text
    assert not (suite_dir / "meta.json").exists()  # nothing written

    main(["--status", "planner-u", "--save-results"])  # a committed folder
    out = capsys.readouterr().out
    assert out.startswith("Suite planner-u (v1) in ") and "| PointMaze-U-v0 | sac_her | 20k | 0 1 2 | - |" in out
    os.makedirs(tmp_path / "old" / "status")
    (tmp_path / "old" / "status" / "meta.json").write_text(json.dumps({"suite_version": 1}))
    with pytest.raises(ValueError, match="version 1, the suite is now version"):
        suite_status(dataclasses.replace(suite, version=2), out=tmp_path / "old")


@needs_git
def test_runs_being_added_do_not_mark_the_code_dirty(tmp_path):
    """A suite's new runs and its updated meta.json under benchmarks/results/ leave 'dirty' False; code changes set it."""
    from sb3_ve.benchmark.provenance import git_info

    repo = tmp_path / "repo"
    (repo / "benchmarks" / "results" / "pointmaze" / "runs").mkdir(parents=True)
    (repo / "code.py").write_text("x = 1\n")
    meta = repo / "benchmarks" / "results" / "pointmaze" / "meta.json"
    meta.write_text("{}")
    _git(repo, "init", "-q")
    _git(repo, "add", "code.py", str(meta))
    _git(repo, "commit", "-qm", "code")
    (repo / "benchmarks" / "results" / "pointmaze" / "runs" / "result.json").write_text("{}")
    meta.write_text('{"runs": {}}')
    assert git_info(repo) == {"commit": _git(repo, "rev-parse", "HEAD").strip(), "dirty": False}
    (repo / "notes.py").write_text("y = 2\n")
    assert git_info(repo)["dirty"] is True  # an untracked file elsewhere may be code
    (repo / "notes.py").unlink()
    (repo / "code.py").write_text("x = 2\n")
    assert git_info(repo)["dirty"] is True


@needs_git
def test_result_file_header_names_command_commit_and_versions(monkeypatch):
    """Every benchmark script's result file starts with its command, this checkout's commit, torch and Python."""
    import platform
    import sys

    import torch as th

    from sb3_ve.benchmark.provenance import git_info, result_file_header

    monkeypatch.setattr(sys, "orig_argv", ["python", "benchmarks/update_speed.py", "--out", "x y.json"], raising=False)
    header = result_file_header(steps=20, timing="fastest round")
    assert header["command"] == "python benchmarks/update_speed.py --out 'x y.json'"
    assert {key: header[key] for key in ("commit", "dirty")} == git_info()
    assert header["torch"].startswith(th.__version__.split("+")[0]) and header["python"] == platform.python_version()
    assert (header["steps"], header["timing"]) == (20, "fastest round")


def test_a_setting_named_since_a_run_was_made_matches_the_value_it_had(tmp_path):
    """
    A committed run made before a file named one of SETTINGS_ADDED_LATER (RIS before ris.yml said subgoal_train_freq: 1)
    is finished for a spec with that setting at its old value, and made with other settings for any other value.
    """
    import dataclasses

    from sb3_ve.benchmark.matrix import build_matrix
    from sb3_ve.benchmark.store import SETTINGS_ADDED_LATER, check_finished_run

    suite = get_suite("pointmaze")
    spec = next(s for s in build_matrix(suite, methods=["ris"], envs=["sb3_ve/PointMaze-U-v0"]) if s.seed == 0)
    assert spec.hyperparams["planner_kwargs"]["subgoal_train_freq"] == SETTINGS_ADDED_LATER["subgoal_train_freq"] == 1
    old = dataclasses.asdict(spec)
    # recorded in sb3-ve 0.1's spelling: the planner's switches as flat VESAC arguments, pi^h's beside policy_kwargs
    planner = {key: value for key, value in old["hyperparams"].pop("planner_kwargs").items() if key != "subgoal_train_freq"}
    policy_kwargs = old["hyperparams"]["policy_kwargs"]
    old["hyperparams"].update(planner, subgoal_net_arch=policy_kwargs.pop("subgoal_net_arch"))
    run = tmp_path / spec.key
    run.mkdir(parents=True)
    (run / "result.json").write_text(json.dumps({"spec": old}, default=str))
    assert check_finished_run(tmp_path, spec)
    planner = {**spec.hyperparams["planner_kwargs"], "subgoal_train_freq": 2}
    changed = dataclasses.replace(spec, hyperparams={**spec.hyperparams, "planner_kwargs": planner})
    with pytest.raises(ValueError, match=r"subgoal_train_freq: 1 there, 2 now"):
        check_finished_run(tmp_path, changed)
