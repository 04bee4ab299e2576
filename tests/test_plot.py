"""Plots: learning curves over seeds, task-density heat map, planned subgoals (PNG files and figure contents)."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import pytest

pytest.importorskip("matplotlib")

from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.patches import Rectangle

from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.benchmark.metrics import seed_curves
from sb3_ve.callbacks import EARLY_STOP_FILE
from sb3_ve.envs.maze_grid import MazeGrid
from sb3_ve.plot import find_runs, main, plot_learning_curves, plot_subgoals, plot_task_density, read_runs, run_info

ENV = "sb3_ve/PointMaze-U-v0"


def _fake_run(folder, method, env, seed, values):
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps({"method": method, "env": env, "seed": seed}))
    with open(folder / "evaluations.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["timesteps", "time_elapsed", "success_random", "final_distance_random"])
        for i, value in enumerate(values):
            writer.writerow([1000 * (i + 1), i, value, 1 - value])


@pytest.fixture
def fake_runs(tmp_path):
    """2 envs x 2 methods x 2 seeds of evaluations.csv."""
    for env in (ENV, "sb3_ve/PointMaze-S-v0"):
        for method, base in (("sac_her", 0.1), ("ve", 0.3)):
            for seed in (0, 1):
                _fake_run(
                    tmp_path / env.replace("/", "-") / method / str(seed), method, env, seed, [base, base + 0.1 * seed + 0.2]
                )
    return tmp_path


def _png_ok(path):
    assert path.is_file() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learning_curves(fake_runs, tmp_path):
    """One panel per env, one mean line and one std band per method, labelled axes and a legend."""
    out = tmp_path / "curves.png"
    fig = plot_learning_curves([fake_runs], metric="success_random", out=out)
    _png_ok(out)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 2
    for ax in axes:
        assert [line.get_label() for line in ax.get_lines()] == ["sac_her (2 seeds)", "ve (2 seeds)"]
        assert sum(isinstance(c, PolyCollection) for c in ax.collections) == 2
        assert ax.get_xlabel() == "environment steps" and ax.get_ylabel() == "success rate, random tasks"
        assert [text.get_text() for text in ax.get_legend().get_texts()] == ["sac_her (2 seeds)", "ve (2 seeds)"]
    ve_line = axes[0].get_lines()[1]
    assert list(ve_line.get_ydata()) == pytest.approx([0.3, 0.55])  # mean over seeds: (0.5 + 0.6) / 2


def test_one_evaluation_gives_visible_points(tmp_path):
    """A run with a single evaluation is drawn as a marker per method (a line of one point is invisible)."""
    for method, value in (("sac_her", 0.2), ("ve", 0.6)):
        for seed in (0, 1):
            _fake_run(tmp_path / "runs" / method / str(seed), method, ENV, seed, [value + 0.1 * seed])
    out = tmp_path / "one.png"
    fig = plot_learning_curves([tmp_path / "runs"], out=out)
    _png_ok(out)
    (ax,) = [ax for ax in fig.axes if ax.get_visible()]
    lines = ax.get_lines()
    assert [line.get_label() for line in lines] == ["sac_her (2 seeds)", "ve (2 seeds)"]
    for line, mean in zip(lines, (0.25, 0.65), strict=True):
        assert line.get_marker() == "o" and line.get_markersize() > 0
        assert list(line.get_xdata()) == [1000] and list(line.get_ydata()) == pytest.approx([mean])
    # the points are inside the axes, and the +- std shows as a bar
    assert ax.get_xlim()[0] < 1000 < ax.get_xlim()[1]
    bars = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(bars) == 2 and bars[0].get_segments()[0][:, 1] == pytest.approx([0.2, 0.3])
    # long curves: no markers unless asked for
    long_runs = tmp_path / "long"
    _fake_run(long_runs / "ve" / "0", "ve", ENV, 0, [0.01 * i for i in range(40)])
    assert plot_learning_curves([long_runs]).axes[0].get_lines()[0].get_marker() in (None, "None", "")
    assert plot_learning_curves([long_runs], markers=True).axes[0].get_lines()[0].get_marker() == "o"


def test_curves_cli_and_run_lookup(fake_runs, tmp_path):
    """The CLI writes the PNG; run directories are found recursively and described by run.json."""
    runs = find_runs([fake_runs])
    assert len(runs) == 8
    assert run_info(runs[0])["method"] in ("sac_her", "ve")
    out = tmp_path / "cli.png"
    main(["curves", str(fake_runs), "--metric", "final_distance_random", "--out", str(out)])
    _png_ok(out)
    with pytest.raises(FileNotFoundError):
        find_runs([tmp_path / "missing"])


def test_curves_refuse_an_unknown_metric(fake_runs, tmp_path, capsys):
    """A metric no run has: the error lists the runs' metrics, the exit status is not 0 and no PNG is written."""
    out = tmp_path / "typo.png"
    with pytest.raises(SystemExit) as exit_info:
        main(["curves", str(fake_runs), "--metric", "success_hardst", "--out", str(out)])
    assert exit_info.value.code != 0 and not out.exists()
    error = capsys.readouterr().err
    assert "'success_hardst'" in error and "--metric" in error
    assert "final_distance_random, success_random" in error and "time_elapsed" in error
    with pytest.raises(ValueError, match="success_hardst"):
        plot_learning_curves([fake_runs], metric="success_hardst")


def _steps_run(folder, seed, steps, values, stopped=False):
    """A run directory evaluated at ``steps``; ``stopped``: its stop rule ended it (early_stop.json)."""
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps({"method": "ve", "env": ENV, "seed": seed}))
    with open(folder / "evaluations.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["timesteps", "success_hardest"])
        writer.writerows(zip(steps, values, strict=True))
    if stopped:
        (folder / EARLY_STOP_FILE).write_text(json.dumps({"timesteps": steps[-1]}))


def test_curves_align_seeds_as_the_benchmark_does(tmp_path):
    """
    python -m sb3_ve.plot and the benchmark's plots align seeds alike (sb3_ve.benchmark.metrics.seed_curves): on
    every evaluated step, a run stopped early with its final evaluation to the end, seeds evaluated at other steps
    with their latest value. (The plot used to keep only the steps every seed has: its curve ended where the first
    seed stopped, 2k here, and seeds evaluated at other steps left no common step.)
    """
    _steps_run(tmp_path / "a" / "0", 0, [1000, 2000, 3000, 4000], [0.0, 0.5, 0.6, 0.7])
    _steps_run(tmp_path / "a" / "1", 1, [1000, 2000], [0.2, 0.9], stopped=True)
    (line,) = plot_learning_curves([tmp_path / "a"], metric="success_hardest").axes[0].get_lines()
    assert list(line.get_xdata()) == [1000, 2000, 3000, 4000]
    assert list(line.get_ydata()) == pytest.approx([0.1, 0.7, 0.75, 0.8])  # seed 1 counts with 0.9 after it stopped
    runs = read_runs(find_runs([tmp_path / "a"]))
    steps, values = seed_curves(runs, "success_hardest")
    assert list(steps) == [1000, 2000, 3000, 4000] and values[1].tolist() == [0.2, 0.9, 0.9, 0.9]
    # seeds evaluated at other steps: each with its latest evaluation; a run that did not stop says nothing after
    # its last evaluation, and the mean there is over the seeds with a value
    _steps_run(tmp_path / "b" / "0", 0, [1000, 2000, 3000], [0.1, 0.2, 0.3])
    _steps_run(tmp_path / "b" / "1", 1, [1500, 2500], [0.5, 0.7])
    (line,) = plot_learning_curves([tmp_path / "b"], metric="success_hardest").axes[0].get_lines()
    assert list(line.get_xdata()) == [1000, 1500, 2000, 2500, 3000]
    assert list(line.get_ydata()) == pytest.approx([0.1, 0.3, 0.35, 0.45, 0.3])


@pytest.fixture(scope="module")
def saved_vesac(tmp_path_factory):
    """A tiny VESAC on the U-maze (400 steps, flow warmed up) saved with its replay buffer."""
    folder = tmp_path_factory.mktemp("vesac")
    model = VESAC(
        "MultiInputPolicy",
        gym.make(ENV, max_episode_steps=40),
        replay_buffer_class=VirtualExperienceReplayBuffer,
        replay_buffer_kwargs=dict(n_candidates=4, density_batch_size=64, density_warmup_updates=2, density_train_freq=1),
        batch_size=32,
        learning_starts=100,
        buffer_size=2_000,
        policy_kwargs=dict(net_arch=[16, 16], subgoal_net_arch=[16, 16]),
        n_subgoal_samples=2,
        seed=0,
    )
    model.learn(400)
    model.save(folder / "model")
    model.save_replay_buffer(folder / "replay_buffer")
    return folder


def test_task_density_heat_map(saved_vesac, tmp_path):
    """The density of the saved flow over the maze, walls drawn on top, the state marked, a colorbar."""
    out = tmp_path / "density.png"
    fig = plot_task_density(saved_vesac / "replay_buffer.pkl", ENV, out=out, resolution=40)
    _png_ok(out)
    ax, colorbar = fig.axes
    walls = sum(row.count(1) for row in MazeGrid("U").maze_map)
    assert sum(isinstance(patch, Rectangle) for patch in ax.patches) == walls
    assert colorbar.get_ylabel() == "e(s, g) / max e(s, .)"
    assert ax.get_xlabel() == "x" and ax.get_ylabel() == "y"
    assert [text.get_text() for text in ax.get_legend().get_texts()] == ["state s"]
    assert "task density" in ax.get_title()


def test_planned_subgoals(saved_vesac, tmp_path):
    """Start, goal, planned and oracle subgoal per task on the maze, with a legend of the markers."""
    out = tmp_path / "subgoals.png"
    fig = plot_subgoals(saved_vesac / "model.zip", ENV, n_tasks=3, out=out)
    _png_ok(out)
    (ax,) = fig.axes
    assert len(ax.get_lines()) == 3 * 5  # path, start, goal, planned subgoal, oracle subgoal
    assert [text.get_text() for text in ax.get_legend().get_texts()] == [
        "start",
        "goal",
        "planned subgoal (mean)",
        "oracle subgoal",
    ]
    assert sum(isinstance(patch, Rectangle) for patch in ax.patches) == sum(row.count(1) for row in MazeGrid("U").maze_map)


def test_maze_plots_need_a_maze(saved_vesac):
    """Non-maze envs are refused with a clear error."""
    with pytest.raises(ValueError, match="not an sb3-ve maze"):
        plot_subgoals(saved_vesac / "model.zip", "sb3_ve/Reacher7DoF-v0", n_tasks=1)


def test_density_refuses_a_buffer_of_another_maze(saved_vesac, tmp_path, capsys):
    """A U-maze buffer is not drawn over the S maze: both envs are named, nothing is written."""
    with pytest.raises(ValueError, match=r"filled on sb3_ve/PointMaze-U-v0, not on sb3_ve/PointMaze-S-v0"):
        plot_task_density(saved_vesac / "replay_buffer.pkl", "sb3_ve/PointMaze-S-v0", resolution=10)
    out = tmp_path / "density.png"
    buffer = str(saved_vesac / "replay_buffer.pkl")
    with pytest.raises(SystemExit) as exit_info:
        main(["density", buffer, "--env", "sb3_ve/PointMaze-S-v0", "--resolution", "10", "--out", str(out)])
    assert exit_info.value.code != 0 and not out.exists()
    assert "--env sb3_ve/PointMaze-U-v0" in capsys.readouterr().err


def test_density_without_a_saved_buffer_names_the_training_flag(tmp_path, capsys):
    """A run trained without --save-replay-buffer: the error says the buffer is missing and how to save one."""
    missing = tmp_path / "run" / "replay_buffer.pkl"
    with pytest.raises(FileNotFoundError, match="--save-replay-buffer") as caught:
        plot_task_density(missing, ENV)
    assert f"No replay buffer at {missing}:" in str(caught.value) and ".pkl.pkl" not in str(caught.value)
    with pytest.raises(SystemExit) as exit_info:
        main(["density", str(missing), "--env", ENV, "--out", str(tmp_path / "density.png")])
    assert exit_info.value.code != 0 and not (tmp_path / "density.png").exists()
    error = capsys.readouterr().err
    assert "--save-replay-buffer" in error and ".pkl.pkl" not in error
