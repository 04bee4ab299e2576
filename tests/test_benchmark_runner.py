"""Benchmark runner: matrices, resume without redoing finished runs, aggregate with bootstrap CIs, plots, Ray backend."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("rl_zoo3")

from sb3_ve.benchmark import (
    DEFAULT_OUT,
    METHODS,
    RESULTS_BEGIN,
    RESULTS_END,
    SUITES,
    StopRule,
    Suite,
    aggregate,
    bootstrap_ci,
    build_matrix,
    format_table,
    get_suite,
    load_hyperparams,
    main,
    merge,
    run_suite,
    train_command,
)

U_MAZE = "sb3_ve/PointMaze-U-v0"


def test_suites_build_their_matrices():
    """
    Every suite builds a run per env x method x seed of its cells. A run's hyperparameters are the shipped file's
    entry, then the suite's overrides for every algorithm, then those for its algorithm, then the method's; mappings
    merge key by key.
    """
    for suite in SUITES.values():
        specs = build_matrix(suite)
        assert len(specs) == sum(len(seeds) for _, _, seeds in suite.cells())
        assert {spec.env for spec in specs} == set(suite.envs)
        assert len({spec.key for spec in specs}) == len(specs)
    overrides = {"all": {"batch_size": 77, "replay_buffer_kwargs": {"n_candidates": 5}}, "vesac": {"batch_size": 88}}
    custom = Suite(
        "custom",
        "",
        (U_MAZE,),
        ("sac_her", "ve_uniform"),
        (0,),
        {U_MAZE: 100},
        ("success_random",),
        eval_freqs={U_MAZE: 50},
        hyperparams=overrides,
    )
    specs = {spec.method: spec for spec in build_matrix(custom)}
    assert specs["sac_her"].algo == "sac" and specs["ve_uniform"].algo == "vesac"
    assert specs["sac_her"].hyperparams["batch_size"] == 77 and specs["ve_uniform"].hyperparams["batch_size"] == 88
    file_entry = load_hyperparams("vesac", U_MAZE)
    assert specs["ve_uniform"].hyperparams["replay_buffer_kwargs"] == {
        **file_entry["replay_buffer_kwargs"],
        "n_candidates": 5,
        **METHODS["ve_uniform"].hyperparams["replay_buffer_kwargs"],
    }
    assert specs["ve_uniform"].hyperparams["learning_rate"] == file_entry["learning_rate"]
    assert all(spec.eval_freq == 50 and spec.hyperparams["n_timesteps"] == 100 for spec in specs.values())
    smoke = build_matrix(get_suite("smoke"), timesteps=123)
    assert {spec.timesteps for spec in smoke} == {123} and all(s.hyperparams["n_timesteps"] == 123 for s in smoke)
    # policy_kwargs merge key by key: the suite's net_arch for all, its subgoal_net_arch for VESAC, the file's pi^h rate
    for spec in smoke:
        expected = {"net_arch": [32, 32]}
        if spec.algo == "vesac":
            expected.update(subgoal_net_arch=[32, 32], subgoal_learning_rate=1e-4)
        assert spec.hyperparams["policy_kwargs"] == expected, spec.method
    assert {spec.key for spec in smoke} >= {"runs/sb3_ve-PointMaze-U-v0/ve/seed_1"}


def _assert_differs_only_in(spec, plain, *keys: str) -> None:
    """spec runs plain's algorithm with plain's hyperparameters but for ``keys``."""
    assert spec.algo == plain.algo
    assert {k: v for k, v in spec.hyperparams.items() if k not in keys} == {
        k: v for k, v in plain.hyperparams.items() if k not in keys
    }


def test_horizon_switch_has_its_baseline_on_the_same_env():
    """
    planner-u's ve_action_repeat4 and sac_her_action_repeat4 make the same 4-step env, and differ from ve and sac_her
    only there (the horizon switch is measured against SAC + HER on its own env).
    """
    specs = {spec.method: spec for spec in build_matrix(get_suite("planner-u"), seeds=[0])}
    four_step = {"action_repeat": 4, "max_episode_steps": 75}
    assert specs["ve_action_repeat4"].hyperparams["env_kwargs"] == four_step
    assert specs["sac_her_action_repeat4"].hyperparams["env_kwargs"] == four_step
    for method, plain in (("ve_action_repeat4", "ve"), ("sac_her_action_repeat4", "sac_her")):
        _assert_differs_only_in(specs[method], specs[plain], "env_kwargs")
    assert ("ve_action_repeat4", "sac_her_action_repeat4") in get_suite("planner-u").ratios
    # the 4-step env covers the plain env's 300 simulation steps per episode
    env = gym.make(U_MAZE, **four_step)
    assert env.spec.max_episode_steps * env.unwrapped.action_repeat == gym.make(U_MAZE).spec.max_episode_steps
    env.close()


def test_target_rate_switch_has_its_baseline_with_the_same_tau():
    """
    planner-u's ve_tau02 and sac_her_tau02 set tau to 0.02 (the hyperparameter files' 5e-3 otherwise) and differ from
    ve and sac_her only there.
    """
    specs = {spec.method: spec for spec in build_matrix(get_suite("planner-u"), seeds=[0])}
    for method, plain in (("ve_tau02", "ve"), ("sac_her_tau02", "sac_her")):
        assert specs[method].hyperparams["tau"] == 0.02 and specs[plain].hyperparams["tau"] == 0.005
        _assert_differs_only_in(specs[method], specs[plain], "tau")
    assert ("ve_tau02", "sac_her_tau02") in get_suite("planner-u").ratios
    # ve_critic_tau02: the critics' tau of ve_tau02, the prior's of ve
    critic_tau02 = specs["ve_critic_tau02"].hyperparams
    assert critic_tau02["tau"] == 0.02 and critic_tau02["imitation_kwargs"] == {"prior_tau": 0.005}
    # ve_oracle_critic_tau02: ve_critic_tau02's rates with ve_oracle's subgoals (is the oracle's slow start the prior's?)
    assert specs["ve_oracle_critic_tau02"].hyperparams["imitation_kwargs"] == {"subgoal_source": "oracle", "prior_tau": 0.005}
    assert specs["ve_oracle"].hyperparams["imitation_kwargs"] == {"subgoal_source": "oracle"}
    _assert_differs_only_in(specs["ve_oracle_critic_tau02"], specs["ve_critic_tau02"], "imitation_kwargs")
    _assert_differs_only_in(specs["ve_oracle_critic_tau02"], specs["ve_oracle"], "tau", "imitation_kwargs")
    # planner-s measures the same pair on S, next to ve (the paper's tau) and ve_v01
    s_specs = {spec.method: spec for spec in build_matrix(get_suite("planner-s"), seeds=[0])}
    assert set(s_specs) == {"ve", "ve_v01", "ve_tau02", "sac_her_tau02"}
    # both planner suites keep the paper's tau, against which the tau cells are switches (the files have 0.02 there)
    assert s_specs["ve"].hyperparams["tau"] == s_specs["ve_v01"].hyperparams["tau"] == 0.005
    assert load_hyperparams("vesac", "sb3_ve/PointMaze-S-v0")["tau"] == 0.02
    _assert_differs_only_in(s_specs["ve_tau02"], s_specs["ve"], "tau")
    assert {("ve_tau02", "ve"), ("ve_tau02", "sac_her_tau02")} <= set(get_suite("planner-s").ratios)


def test_suite_definitions_are_consistent():
    """
    Invariants of every suite: its methods and ratio pairs are in METHODS and every method is run by some suite; a
    ratio's two methods share an env; every budget is a multiple of the env's evaluation frequency; every report step
    is one at which each env evaluates, within some budget; every run's config carries its budget and stop rule.
    """
    used = set()
    for suite in SUITES.values():
        cells = suite.cells()
        assert cells and all(seeds for *_, seeds in cells), suite.name
        for env, method, seeds in cells:
            assert method in METHODS, (suite.name, method)
            assert len(set(seeds)) == len(seeds), (suite.name, env, method)
            used.add(method)
        for method, baseline in suite.ratios:
            assert method in METHODS and baseline in METHODS, (suite.name, method, baseline)
            assert any(method in suite.methods_of(env) and baseline in suite.methods_of(env) for env in suite.envs), (
                suite.name,
                method,
                baseline,
            )
        for env in suite.envs:
            assert suite.timesteps[env] % suite.eval_freq_of(env) == 0, (suite.name, env)
            for step in suite.report_steps:
                assert step % suite.eval_freq_of(env) == 0, (suite.name, env, step)
        assert all(step <= max(suite.timesteps.values()) for step in suite.report_steps), suite.name
        for spec in build_matrix(suite):
            assert spec.hyperparams["n_timesteps"] == spec.timesteps == suite.timesteps[spec.env]
            rule = suite.stop_when.get(spec.env)
            assert spec.stop_rule == (None if rule is None else dataclasses.asdict(rule))
            command = train_command(spec, Path("/run"))
            assert command[command.index("-n") + 1] == str(spec.timesteps)
            assert command[command.index("--goal-eval-freq") + 1] == str(spec.eval_freq)
            assert ("--goal-eval-stop-metric" in command) == (rule is not None)
            if rule is not None:
                assert command[command.index("--goal-eval-stop-metric") + 1] == rule.metric
                assert command[command.index("--goal-eval-stop-evaluations") + 1] == str(rule.evaluations)
    assert used == set(METHODS), f"methods no suite runs: {sorted(set(METHODS) - used)}"


def test_each_method_changes_only_its_overrides():
    """
    A method's run differs from its algorithm's plain method (ve for vesac, sac_her for sac) in the suite only in the
    hyperparameters it overrides, and it sets each of them to its override.
    """
    plain = {"vesac": "ve", "sac": "sac_her"}
    for suite in SUITES.values():
        for env in suite.envs:
            specs = {spec.method: spec for spec in build_matrix(suite, envs=[env], seeds=[0])}
            for name, spec in specs.items():
                method = METHODS[name]
                base = plain.get(method.algo)
                if base is None or base == name:
                    continue
                assert method.hyperparams, name
                _assert_differs_only_in(
                    spec, build_matrix(suite, methods=[base], envs=[env], seeds=[0])[0], *method.hyperparams
                )
                for key, value in method.hyperparams.items():
                    if isinstance(value, dict):
                        assert value.items() <= spec.hyperparams[key].items(), (name, key)
                    else:
                        assert spec.hyperparams[key] == value, (name, key)


def test_committed_runs_are_the_current_matrix():
    """Every committed run of a saveable suite was made with the settings its suite asks for now (so it is resumed)."""
    from sb3_ve.benchmark import RESULTS_DIR, find_results_dir, suite_status

    try:
        results_dir = find_results_dir(RESULTS_DIR)
    except FileNotFoundError:
        pytest.skip("no committed results (not a checkout)")
    checked = 0
    for suite in SUITES.values():
        if not suite.saveable or not (results_dir / suite.name).is_dir():
            continue
        status = suite_status(suite, save_results=True, results_dir=results_dir)
        assert all(not cell["other_settings"] for cell in status["cells"]), (suite.name, status["cells"])
        checked += sum(len(cell["finished"]) for cell in status["cells"])
    assert checked > 0


def test_matrix_selections():
    """--methods, --envs and --seeds select runs; with --save-results only among the suite's own cells."""
    s_maze = "sb3_ve/PointMaze-S-v0"
    suite = Suite(
        "two-mazes",
        "",
        (U_MAZE, s_maze),
        ("sac_her", "ve"),
        (0, 1, 2),
        {U_MAZE: 400, s_maze: 800},
        ("success_random",),
        eval_freq=200,
        env_methods={U_MAZE: ("sac_her", "ve", "ve_uniform")},
        method_seeds={U_MAZE: {"ve": (0, 1, 2, 3, 4)}},
    )
    # a selection: --methods picks methods on each env, --seeds replaces the cells' seeds (experiments)
    picked = build_matrix(suite, methods=["ve"], envs=[U_MAZE, s_maze])
    assert sorted((spec.env, spec.seed) for spec in picked) == [(s_maze, s) for s in range(3)] + [
        (U_MAZE, s) for s in range(5)
    ]
    assert {spec.env: spec.timesteps for spec in picked} == {U_MAZE: 400, s_maze: 800}
    replaced = build_matrix(suite, methods=["ve_uniform"], envs=[s_maze], seeds=[7])  # outside the suite: experiments
    assert [(spec.env, spec.method, spec.seed) for spec in replaced] == [(s_maze, "ve_uniform", 7)]
    # within the suite (--save-results): only its cells
    within = build_matrix(suite, methods=["ve_uniform"], seeds=[0, 2], within_suite=True)
    assert sorted((spec.env, spec.seed) for spec in within) == [(U_MAZE, 0), (U_MAZE, 2)]
    with pytest.raises(ValueError, match="not part of suite 'two-mazes'"):
        build_matrix(suite, methods=["ve_uniform"], envs=[s_maze], within_suite=True)
    with pytest.raises(ValueError, match=r"unused: methods \[\], seeds \[7\]"):
        build_matrix(suite, seeds=[0, 7], within_suite=True)
    with pytest.raises(ValueError, match="has no env"):
        build_matrix(suite, envs=["sb3_ve/PointMaze-U-Constrained-v0"], within_suite=True)


def test_bad_selections_are_refused():
    """Unknown suites, methods and envs, empty seeds, envs without hyperparameters and bad suites give clear errors."""
    with pytest.raises(ValueError, match="Unknown suite"):
        get_suite("atari")
    with pytest.raises(ValueError, match="Unknown method"):
        build_matrix(get_suite("smoke"), methods=["ppo"])
    with pytest.raises(ValueError, match="Unknown env"):
        build_matrix(get_suite("smoke"), envs=["NoSuchEnv-v0"])
    with pytest.raises(ValueError, match=r"Did you mean sb3_ve/PointMaze-U-v0\?"):
        build_matrix(get_suite("smoke"), envs=["PointMaze-U-v0"])
    with pytest.raises(ValueError, match="has no entry"):
        build_matrix(get_suite("smoke"), envs=["sb3_ve/PointMaze-U-Hardest-v0"], timesteps=10)
    with pytest.raises(ValueError, match="at least one seed"):
        build_matrix(get_suite("smoke"), seeds=[])
    with pytest.raises(SystemExit):
        main(["--suite", "nope"])
    with pytest.raises(ValueError, match="not in its envs"):
        Suite("bad", "", (U_MAZE,), ("ve",), (0,), {U_MAZE: 1, "sb3_ve/PointMaze-S-v0": 1}, ("success_random",))
    with pytest.raises(ValueError, match="does not run"):
        Suite("bad", "", (U_MAZE,), ("ve",), (0,), {U_MAZE: 1}, ("success_random",), method_seeds={U_MAZE: {"sac_her": (0,)}})
    with pytest.raises(ValueError, match="success column"):
        StopRule("final_distance_hardest")
    with pytest.raises(ValueError, match="not one of its metrics"):
        Suite("bad", "", (U_MAZE,), ("ve",), (0,), {U_MAZE: 1}, ("success_random",), stop_when={U_MAZE: StopRule()})


def test_merge_and_bootstrap():
    """Overrides merge into nested mappings; the bootstrap interval brackets the mean and collapses for one seed."""
    assert merge({"a": {"x": 1, "y": 2}, "b": 1}, {"a": {"y": 3}, "c": 4}) == {"a": {"x": 1, "y": 3}, "b": 1, "c": 4}
    assert bootstrap_ci([0.5]) == (0.5, 0.5)
    values = [0.2, 0.4, 0.6, 0.8]
    low, high = bootstrap_ci(values)
    assert 0.2 <= low < np.mean(values) < high <= 0.8
    assert bootstrap_ci(values) == (low, high)  # seeded


def test_table_from_aggregates():
    """The Markdown table has a row per env and metric and a 'mean [low, high]' cell per method."""
    results = [
        {"env": U_MAZE, "method": m, "seed": s, "timesteps": 100, "final": {"success_random": v}}
        for m, vs in (("ve", (0.5, 0.7)), ("sac_her", (0.1, 0.3)))
        for s, v in enumerate(vs)
    ]
    summary = aggregate(get_suite("smoke"), results)
    cell = summary["results"][U_MAZE]["ve"]["success_random"]
    assert cell["mean"] == pytest.approx(0.6) and cell["n_seeds"] == 2 and cell["seeds"] == [0, 1]
    table = format_table([summary])
    assert "### smoke (suite v1)" in table
    assert "| env | metric | sac_her | ve |" in table
    assert "| PointMaze-U-v0 | success_random | 0.20 [0.10, 0.30] | 0.60 [0.50, 0.70] |" in table
    assert "| PointMaze-U-v0 | success_hardest | n/a | n/a |" in table
    assert "No time to solve" in table  # no evaluations.csv behind these results


def _result_mtimes(suite_dir):
    return {path: path.stat().st_mtime_ns for path in suite_dir.glob("runs/*/*/*/result.json")}


def test_smoke_suite_runs_and_resumes(tmp_path, capsys):
    """
    The smoke matrix writes per-run CSVs, results, aggregate, plots and metadata; an interrupted matrix
    resumes without redoing finished runs and reruns the unfinished one from scratch.
    """
    suite_dir = tmp_path / "smoke"
    # "interrupted" matrix: seed 0 finished, (ve, seed 1) left half-written by a killed run
    assert run_suite("smoke", out=tmp_path, seeds=[0], jobs=1, plots=False)["launched"] == 2
    finished = _result_mtimes(suite_dir)
    assert len(finished) == 2
    partial = suite_dir / "runs" / "sb3_ve-PointMaze-U-v0" / "ve" / "seed_1"
    partial.mkdir(parents=True)
    (partial / "train.log").write_text("left by a killed run")

    summary = run_suite("smoke", out=tmp_path, jobs=1)  # jobs=2 works too; 1 keeps the test to one core
    assert summary["launched"] == 2
    assert "4 runs, 2 finished, 2 to run" in capsys.readouterr().out
    after = _result_mtimes(suite_dir)
    assert len(after) == 4 and all(after[path] == mtime for path, mtime in finished.items())  # not redone
    assert "left by a killed run" not in (partial / "train.log").read_text()
    for metric in ("success_random", "success_hardest"):
        for method in ("sac_her", "ve"):
            cell = summary["results"][U_MAZE][method][metric]
            assert 0.0 <= cell["ci95"][0] <= cell["mean"] <= cell["ci95"][1] <= 1.0 and cell["n_seeds"] == 2
            times = summary["time_to_solve"]["results"][U_MAZE][method][metric]
            assert set(times) == {"0.5", "0.8"} and times["0.5"]["steps"]["n_seeds"] == 2
        assert (suite_dir / "plots" / f"{metric}.png").stat().st_size > 1000
    assert json.loads((suite_dir / "aggregate.json").read_text())["results"] == summary["results"]
    with open(suite_dir / "results.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 4 and {row["method"] for row in rows} == {"sac_her", "ve"}
    assert {row["timesteps"] for row in rows} == {"400"}
    for row in rows:
        evaluations = suite_dir / row["run_dir"] / "evaluations.csv"
        assert evaluations.read_text().count("\n") == 3  # header + evaluations at 200 and 400 steps
        assert json.loads((suite_dir / row["run_dir"] / "run.json").read_text())["method"] == row["method"]
        assert 0 < float(row["train_time_s"]) < float(row["wall_time_s"]) and row["commit"]
    result = json.loads((partial / "result.json").read_text())
    # the command line of the process that ran the suite (under xdist a worker's, not pytest's)
    assert result["benchmark_command"] == shlex.join(getattr(sys, "orig_argv", sys.argv))
    assert result["git"]["commit"] and result["spec"]["seed"] == 1
    # the machine it trained on, to read its seconds by (another sitting may get another VM)
    assert result["machine"]["cpu"] and result["machine"]["cpus"] == os.cpu_count()
    assert len(result["machine"]["load_average"]) == 3
    meta = json.loads((suite_dir / "meta.json").read_text())
    assert meta["versions"]["packages"]["stable-baselines3"] and meta["command"] and meta["failures"] == []
    assert meta["runs"]["runs/sb3_ve-PointMaze-U-v0/ve/seed_1"]["commit"] == result["git"]["commit"]
    assert meta["runs"]["runs/sb3_ve-PointMaze-U-v0/ve/seed_1"]["cpu"] == result["machine"]["cpu"]

    # the CLI on a finished matrix: nothing to do, nothing rewritten; then the Markdown table
    main(["--suite", "smoke", "--out", str(tmp_path), "--jobs", "1", "--no-plots"])
    assert _result_mtimes(suite_dir) == after
    assert "4 runs, 4 finished, 0 to run" in capsys.readouterr().out
    main(["--table", "--out", str(tmp_path)])
    table = capsys.readouterr().out
    assert "### smoke" in table and "| PointMaze-U-v0 | success_random |" in table
    assert "| PointMaze-U-v0 | hardest >= 0.8 | env steps |" in table and "ve / sac_her" in table
    # every invocation that filled the suite is kept, with the runs it launched
    invocations = json.loads((suite_dir / "meta.json").read_text())["invocations"]
    assert [len(entry["launched"]) for entry in invocations] == [2, 2, 0]
    # a finished run made with other settings is never silently reused nor overwritten
    with pytest.raises(ValueError, match=r"made with other settings.*timesteps: 400 there, 300 now"):
        run_suite("smoke", out=tmp_path, seeds=[0], timesteps=300, jobs=1)
    assert _result_mtimes(suite_dir) == after
    # the README's generated section is replaced between its markers, the rest kept
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{RESULTS_BEGIN}\nold table\n{RESULTS_END}\n\nafter\n")
    main(["--table", "--out", str(tmp_path), "--update-readme", str(readme)])
    text = readme.read_text()
    assert "old table" not in text and "### smoke" in text and text.startswith("# title") and text.endswith("after\n")
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="benchmark-results:begin"):
        main(["--table", "--out", str(tmp_path), "--update-readme", str(readme)])


def test_methods_name_shipped_hyperparameter_files():
    """Every method's algorithm has a shipped hyperparameter file with an entry for the U maze."""
    for method in METHODS.values():
        assert load_hyperparams(method.algo, U_MAZE)["policy"] == "MultiInputPolicy", method.name


def test_list_prints_every_matrix(capsys):
    """--list names each suite's envs with budget, evaluation frequency, methods with their seeds and stop rule, and
    every method with its algorithm and description."""
    main(["--list"])
    text = capsys.readouterr().out
    lines = text.splitlines()
    for suite in SUITES.values():
        start = lines.index(f"{suite.name} (v{suite.version}): {suite.description}")
        block = lines[start + 1 : start + 1 + len(suite.envs)]
        for env in suite.envs:
            line = next(line for line in block if line.startswith(f"  {env.removeprefix('sb3_ve/')}: "))
            assert f"{suite.timesteps[env]:,} steps, evaluation every {suite.eval_freq_of(env):,}" in line
            for method in suite.methods_of(env):
                seeds = suite.seeds_of(env, method)
                assert f"{method} x {len(seeds)} (seeds {' '.join(map(str, seeds))})" in line, (suite.name, env, method)
            rule = suite.stop_when.get(env)
            assert (rule is not None and rule.describe() in line) or (rule is None and "stop once" not in line)
    for method in METHODS.values():
        assert f"method {method.name} ({method.algo}): {method.description}" in text


def test_ray_backend(tmp_path):
    """A tiny matrix runs as Ray tasks on a local Ray instance and lands in the same result files."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        summary = run_suite("smoke", out=tmp_path, methods=["ve"], seeds=[0], backend="ray", plots=False)
    finally:
        ray.shutdown()
    assert summary["launched"] == 1
    run = tmp_path / "smoke" / "runs" / "sb3_ve-PointMaze-U-v0" / "ve" / "seed_0"
    result = json.loads((run / "result.json").read_text())
    assert (run / result["run_dir"] / "evaluations.csv").is_file() and (run / "train.log").is_file()
    assert "success_random" in summary["results"]["sb3_ve/PointMaze-U-v0"]["ve"]


def test_default_folder_is_ignored_by_git():
    """Experiments go to logs/benchmarks/ by default, a folder .gitignore ignores."""
    assert Path(DEFAULT_OUT) == Path("logs/benchmarks")
    root = Path(__file__).resolve().parents[1]
    if subprocess.run(["git", "rev-parse", "--git-dir"], cwd=root, capture_output=True, check=False).returncode != 0:
        pytest.skip("not a git checkout (e.g. an unpacked sdist)")
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", "logs/benchmarks/pointmaze/aggregate.json"], cwd=root, check=False
    ).returncode
    assert ignored == 0


def test_invocations_side_by_side_keep_each_others_entries():
    """Two invocations filling one suite folder at once: the one finishing last keeps the other's entry."""
    from sb3_ve.benchmark.provenance import merge_invocations

    earlier = {"command": "resume", "started": "2026-12-17T04:00:00+0000", "finished": "2026-12-17T04:30:00+0000"}
    ours_at_start = {"command": "ours --seeds 3", "started": "2026-12-17T05:10:00+0000"}
    other = {"command": "other --seeds 4", "started": "2026-12-17T05:20:00+0000"}
    ours = [earlier, {**ours_at_start, "finished": "2026-12-17T05:40:00+0000"}]
    on_disk = [earlier, ours_at_start, other]  # the other invocation wrote meta.json after ours started
    merged = merge_invocations(ours, on_disk)
    assert [entry["command"] for entry in merged] == ["resume", "ours --seeds 3", "other --seeds 4"]
    assert merged[1]["finished"] == "2026-12-17T05:40:00+0000"
    # the other one finishes first; ours, which read it when it started, must not drop its "finished" when it ends
    other_done = {**other, "finished": "2026-12-17T05:30:00+0000"}
    ours_later = [earlier, ours_at_start, other, {"command": "ours 2", "started": "2026-12-17T05:25:00+0000", "finished": "x"}]
    merged = merge_invocations(ours_later, [earlier, ours_at_start, other_done])
    assert [entry.get("finished") for entry in merged] == [earlier["finished"], None, other_done["finished"], "x"]
