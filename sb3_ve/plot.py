"""
Figures of the paper from sb3-ve runs (matplotlib, PNG).

Usage::

    # learning curves (paper Fig. 4): mean over seeds, shaded +- one standard deviation, methods overlaid
    python -m sb3_ve.plot curves logs/ benchmarks/results/planner-u/runs --metric success_random --out curves.png
    # task density e(s, .) over the maze for a fixed s (Fig. 5), from a saved VE replay buffer
    python -m sb3_ve.plot density logs/vesac/sb3_ve-PointMaze-U-v0_1/replay_buffer.pkl \\
        --env sb3_ve/PointMaze-U-v0 --out density.png
    # planned subgoals of sampled tasks (Fig. 13), from a saved VESAC model
    python -m sb3_ve.plot subgoals logs/vesac/sb3_ve-PointMaze-U-v0_1/sb3_ve-PointMaze-U-v0.zip \\
        --env sb3_ve/PointMaze-U-v0 --out subgoals.png

A *run directory* is a folder with an ``evaluations.csv`` (:class:`~sb3_ve.callbacks.GoalEvalCallback`);
``curves`` searches the given folders recursively for them. A run's method, env and seed come from its
``run.json`` (written by :mod:`sb3_ve.benchmark`) or else from RL Zoo's ``<env>/args.yml`` (method = algo).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_ve.benchmark.metrics import seed_curves
from sb3_ve.callbacks import EARLY_STOP_FILE, EVALUATIONS_FILE, read_evaluations
from sb3_ve.envs.maze_grid import MazeGrid
from sb3_ve.envs.mazes import MazeOracle
from sb3_ve.utils import extra_install_hint

with extra_install_hint("sb3_ve.plot (python -m sb3_ve.plot)"):  # matplotlib and pyyaml: the zoo extra
    import matplotlib
    import yaml
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

#: axis labels of the evaluation metrics
METRIC_LABELS = {
    "success_random": "success rate, random tasks",
    "success_hardest": "success rate, hardest task",
    "success_cross_side": "success rate, cross-side tasks",
    "success_far": "success rate, far tasks",
    "final_distance_random": "final xy distance, random tasks",
    "final_distance_hardest": "final xy distance, hardest task",
    "final_distance_cross_side": "final xy distance, cross-side tasks",
    "final_distance_far": "final xy distance, far tasks",
    "subgoal_mse": "subgoal error to the oracle (MSE, xy)",
}


# ---------------------------------------------------------------------------------------------- runs


def run_info(run_dir: str | Path) -> dict[str, Any]:
    """
    Method, env and seed of a run directory.

    :param run_dir: a run directory (it holds ``evaluations.csv``)
    :return: ``{"method": ..., "env": ..., "seed": ...}`` from ``run.json``, else from RL Zoo's
        ``<env>/args.yml`` (method = algo), else the folder names
    """
    run_dir = Path(run_dir)
    if (run_dir / "run.json").is_file():
        info = json.loads((run_dir / "run.json").read_text())
        return {"method": info["method"], "env": info["env"], "seed": info.get("seed")}
    for args_file in sorted(run_dir.glob("*/args.yml")):
        with open(args_file) as file:
            args = yaml.load(file, Loader=yaml.UnsafeLoader)  # RL Zoo writes an OrderedDict (python tags)
        return {"method": args["algo"], "env": args["env"], "seed": args.get("seed")}
    return {"method": run_dir.parent.name, "env": "unknown env", "seed": run_dir.name}


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """
    Run directories under the given folders (each folder holding an ``evaluations.csv``, searched recursively).

    :param paths: run directories or folders containing them
    :return: the run directories, sorted
    :raises FileNotFoundError: if a path does not exist or no run is found
    """
    runs: set[Path] = set()
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"No such run directory or folder: {path}")
        runs.update(csv_file.parent for csv_file in path.rglob(EVALUATIONS_FILE))
    if not runs:
        raise FileNotFoundError(f"No {EVALUATIONS_FILE} found under {[str(p) for p in paths]}.")
    return sorted(runs)


def read_runs(runs: Sequence[Path]) -> list[dict[str, Any]]:
    """
    The evaluations of run directories, as :func:`~sb3_ve.benchmark.metrics.seed_curves` takes them.

    :param runs: run directories (each holds ``evaluations.csv``)
    :return: per run ``{"evaluations": column -> values, "stopped_early": whether its stop rule ended it early}``
        (the run directory holds ``early_stop.json``)
    """
    return [{"evaluations": read_evaluations(run), "stopped_early": (run / EARLY_STOP_FILE).is_file()} for run in runs]


#: curves with at most this many evaluations get a marker at each (see :func:`plot_learning_curves`)
MAX_MARKED_EVALUATIONS = 25


def plot_learning_curves(
    paths: Sequence[str | Path],
    metric: str = "success_random",
    out: str | Path | None = None,
    title: str | None = None,
    markers: bool | None = None,
) -> Figure:
    """
    Learning curves (paper Fig. 4): one panel per env, one line per method (mean over seeds) with a
    shaded band of +- one standard deviation over seeds.

    Seeds are aligned as in the benchmark's plots and tables (:func:`~sb3_ve.benchmark.metrics.seed_curves`):
    on every step any seed was evaluated at, each seed with its latest evaluation, a run stopped early
    with its final one to the end; the mean and the band are over the seeds with a value at a step. A
    curve of a single evaluation is a point (its marker), with its +- one standard deviation as a
    vertical bar. Panels of envs whose runs lack the metric say so.

    :param paths: run directories or folders containing them (see :func:`find_runs`)
    :param metric: column of ``evaluations.csv`` to plot (e.g. ``success_random``, ``success_hardest``,
        ``success_cross_side``, ``final_distance_random``, ``subgoal_mse``)
    :param out: PNG path to write (None: do not save)
    :param title: figure title
    :param markers: a marker at each evaluation; None: for curves of at most
        :data:`MAX_MARKED_EVALUATIONS` evaluations (always for a single one, which a line alone cannot show)
    :return: the figure
    :raises ValueError: for a metric that no run has (the error lists the runs' metrics)
    """
    groups: dict[str, dict[str, list[Path]]] = defaultdict(lambda: defaultdict(list))
    found = find_runs(paths)
    evaluations = dict(zip(found, read_runs(found), strict=True))
    for run in found:
        info = run_info(run)
        groups[str(info["env"])][str(info["method"])].append(run)
    columns = sorted({column for run in evaluations.values() for column in run["evaluations"]} - {"timesteps"})
    if metric not in columns:
        raise ValueError(
            f"No run under {[str(p) for p in paths]} has the metric {metric!r} ({len(found)} runs): pass --metric "
            f"one of their evaluations.csv columns: {', '.join(columns)}."
        )
    envs = sorted(groups)
    # one colour per method in every panel
    colors = {method: f"C{i % 10}" for i, method in enumerate(sorted({m for by_method in groups.values() for m in by_method}))}
    n_cols = min(len(envs), 3)
    n_rows = math.ceil(len(envs) / n_cols)
    fig = Figure(figsize=(5 * n_cols, 3.8 * n_rows))
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for ax, env in zip(axes.flat, envs, strict=False):
        for method in sorted(groups[env]):
            steps, values = seed_curves([evaluations[run] for run in groups[env][method]], metric)
            if steps.size == 0:
                continue  # metric not measured for this env (e.g. no cross-side tasks)
            with warnings.catch_warnings():  # a step where no seed has a value: "mean of empty slice"
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
            label = f"{method} ({len(values)} seed{'s' if len(values) > 1 else ''})"
            marked = len(steps) <= MAX_MARKED_EVALUATIONS if markers is None else markers or len(steps) == 1
            ax.plot(steps, mean, color=colors[method], label=label, marker="o" if marked else None, markersize=5)
            ax.fill_between(steps, mean - std, mean + std, color=colors[method], alpha=0.25, linewidth=0)
            if len(steps) == 1:  # a band of one step has no width
                ax.vlines(steps, mean - std, mean + std, color=colors[method], alpha=0.5, linewidth=3)
        ax.set_title(env.removeprefix("sb3_ve/"))
        ax.set_xlabel("environment steps")
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        if metric.startswith("success"):
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        else:
            ax.text(0.5, 0.5, f"no {metric}", ha="center", va="center", transform=ax.transAxes)
    for ax in axes.flat[len(envs) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, out)
    return fig


# ---------------------------------------------------------------------------------------------- mazes
def maze_of(env_id: str, env_kwargs: dict[str, Any] | None = None) -> tuple[MazeGrid, MazeOracle, gym.Env]:
    """
    Grid, oracle and env of a maze id.

    :param env_id: a registered maze id (``sb3_ve/PointMaze-U-v0``, ...)
    :param env_kwargs: keyword arguments of ``gym.make``
    :raises ValueError: if the env is not one of sb3-ve's mazes
    """
    env = gym.make(env_id, **(env_kwargs or {}))
    grid, oracle = getattr(env.unwrapped, "grid", None), getattr(env.unwrapped, "oracle", None)
    if not isinstance(grid, MazeGrid) or not isinstance(oracle, MazeOracle):
        env.close()
        raise ValueError(f"{env_id} is not an sb3-ve maze (sb3_ve/PointMaze-*, sb3_ve/AntMaze-*): it has no maze grid.")
    return grid, oracle, env


def draw_maze(ax: Axes, grid: MazeGrid) -> None:
    """
    Draw a maze's walls (grey cells) on world xy axes, with equal aspect and labelled axes.

    :param ax: the axes
    :param grid: the maze grid (world coordinates of gymnasium-robotics)
    """
    size = grid.cell_size
    for i in range(grid.n_rows):
        for j in range(grid.n_cols):
            if grid.maze_map[i][j] == 1:
                x, y = grid.cell_to_xy((i, j))
                ax.add_patch(Rectangle((x - size / 2, y - size / 2), size, size, facecolor="0.35", edgecolor="0.2", zorder=3))
    ax.set_xlim(-grid.x_map_center, grid.x_map_center)
    ax.set_ylim(-grid.y_map_center, grid.y_map_center)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def plot_task_density(
    buffer_path: str | Path,
    env_id: str,
    state_xy: Sequence[float] | None = None,
    out: str | Path | None = None,
    resolution: int = 120,
) -> Figure:
    """
    Heat map of the task density e(s, g) over goals g in the maze, for a fixed state s (paper Fig. 5).

    The density model is the saved buffer's ``buffer.density`` (a
    :class:`~sb3_ve.density.TaskDensityModel`), scored on ``buffer.curriculum.task_features(ag(s), g)``; the state
    and the goals are the agent at rest at the given xy (``oracle.goal_state``, so full-state goals get
    the nominal pose). Values are shown relative to the maximum over the free cells.

    :param buffer_path: a replay buffer saved by ``model.save_replay_buffer`` (``*.pkl``) of a
        :class:`~sb3_ve.VirtualExperienceReplayBuffer`
    :param env_id: the maze id the buffer was filled on (for the walls and the goal format)
    :param state_xy: xy of s (default: the start of the hardest task)
    :param out: PNG path to write (None: do not save)
    :param resolution: grid points per axis
    :return: the figure
    :raises FileNotFoundError: for a missing buffer file (training saves one with ``--save-replay-buffer``)
    :raises ValueError: for a buffer filled on another env than ``env_id`` (both are named)
    """
    from sb3_ve.buffers import VirtualExperienceReplayBuffer, read_replay_buffer

    path = Path(buffer_path)
    if not path.is_file() and not path.with_name(path.name + ".pkl").is_file():
        raise FileNotFoundError(
            f"No replay buffer at {path}: the run did not save one. Train with --save-replay-buffer "
            "(python -m sb3_ve.train ... --save-replay-buffer writes replay_buffer.pkl next to the model), or pass "
            "the replay_buffer.pkl of a run that saved it."
        )
    buffer = read_replay_buffer(path if path.is_file() else path.with_name(path.name + ".pkl"))
    if not isinstance(buffer, VirtualExperienceReplayBuffer):
        raise TypeError(
            f"{buffer_path} holds a {type(buffer).__name__}, not a VirtualExperienceReplayBuffer (no task density)."
        )
    if buffer.density is None:
        raise TypeError(f"{buffer_path}'s buffer has no task density: its goals have no task features.")
    filled_on = getattr(buffer, "env_id", None)
    if filled_on is not None and filled_on != env_id:
        raise ValueError(
            f"{buffer_path} was filled on {filled_on}, not on {env_id}: its task density belongs to the maze it was "
            f"filled on. Pass --env {filled_on} (or the buffer of a run on {env_id})."
        )
    grid, oracle, env = maze_of(env_id)
    env.close()
    if buffer.observation_space["desired_goal"].shape != (oracle.goal_dim,):  # type: ignore[index]
        raise ValueError(
            f"The buffer's goals have shape {buffer.observation_space['desired_goal'].shape}, "  # type: ignore[index]
            f"{env_id}'s have ({oracle.goal_dim},): pass the env the buffer was filled on."
        )
    s_xy = np.asarray(grid.cell_to_xy(grid.hardest_task[0]) if state_xy is None else state_xy, dtype=np.float64)
    xs = np.linspace(-grid.x_map_center, grid.x_map_center, resolution)
    ys = np.linspace(-grid.y_map_center, grid.y_map_center, resolution)
    gx, gy = np.meshgrid(xs, ys)
    goals_xy = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    features = buffer.curriculum.task_features(
        np.repeat(oracle.goal_state(s_xy)[None], len(goals_xy), axis=0), oracle.goal_state(goals_xy)
    )
    log_e = buffer.density.log_density(features).reshape(gx.shape)
    cells = grid.xy_to_cell(goals_xy).reshape(*gx.shape, 2)
    free = np.array([[grid.maze_map[i][j] != 1 for i, j in row] for row in cells])
    log_e = np.where(free & np.isfinite(log_e), log_e, -np.inf)
    density = np.exp(log_e - log_e.max())
    fig = Figure(figsize=(5.5, 5))
    ax = fig.subplots()
    mesh = ax.pcolormesh(gx, gy, np.ma.masked_where(~free, density), shading="auto", cmap="viridis", zorder=1)
    fig.colorbar(mesh, ax=ax, label="e(s, g) / max e(s, .)")
    draw_maze(ax, grid)
    ax.plot(
        *s_xy, marker="*", markersize=16, color="red", markeredgecolor="white", linestyle="none", label="state s", zorder=4
    )
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(f"task density e(s, .), {env_id.removeprefix('sb3_ve/')}\n({buffer.density.n_updates} flow updates)")
    fig.tight_layout()
    _save(fig, out)
    return fig


def plot_subgoals(
    model_path: str | Path,
    env_id: str,
    n_tasks: int = 8,
    seed: int = 0,
    out: str | Path | None = None,
) -> Figure:
    """
    Planned subgoals of a VESAC model for sampled tasks, with the oracle subgoals (paper Fig. 13).

    For each task (a reset of the env, seeds ``seed, seed + 1, ...``) it draws the start, the goal, the
    subgoal network's mean subgoal(s) (the achieved-goal xy of each subgoal state) joined by a dashed
    path, and the oracle subgoal (midpoint of the shortest grid path) as a hollow marker.

    :param model_path: a saved :class:`~sb3_ve.VESAC` model (``.zip``), trained without VecNormalize
    :param env_id: the maze id it was trained on
    :param n_tasks: number of tasks drawn
    :param seed: reset seed of the first task
    :param out: PNG path to write (None: do not save)
    :return: the figure
    """
    from sb3_ve.vesac import VESAC

    if n_tasks < 1:
        raise ValueError(f"n_tasks must be >= 1, got {n_tasks}.")
    model = VESAC.load(str(model_path), device="cpu")
    grid, oracle, env = maze_of(env_id)
    observations = [env.reset(seed=seed + i)[0] for i in range(n_tasks)]
    env.close()
    batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    obs_tensor, _ = model.policy.obs_to_tensor(batch)
    with th.no_grad():
        mean, _ = model.policy.plan(obs_tensor)
    # a vector env's subgoal is a state [observation, achieved_goal]: its goal part starts with the xy
    subgoals_xy = model.policy.goal_of_state(mean)[..., :2].cpu().numpy()  # (n_tasks, k, 2)
    oracle_xy = oracle.subgoal_xy(batch, batch["desired_goal"])
    fig = Figure(figsize=(5.5, 5))
    ax = fig.subplots()
    draw_maze(ax, grid)
    colors = matplotlib.colormaps["tab10"]
    for i in range(n_tasks):
        color = colors(i % 10)
        start, goal = batch["achieved_goal"][i, :2], batch["desired_goal"][i, :2]
        path = np.vstack([start, subgoals_xy[i], goal])
        ax.plot(path[:, 0], path[:, 1], linestyle="--", color=color, linewidth=1.2, zorder=4)
        ax.plot(*start, marker="o", color=color, markersize=8, linestyle="none", zorder=5)
        ax.plot(*goal, marker="*", color=color, markersize=14, linestyle="none", zorder=5)
        ax.plot(subgoals_xy[i, :, 0], subgoals_xy[i, :, 1], marker="X", color=color, markersize=9, linestyle="none", zorder=5)
        ax.plot(
            *oracle_xy[i], marker="D", markerfacecolor="none", markeredgecolor=color, markersize=9, linestyle="none", zorder=5
        )
    handles = [
        Line2D([], [], marker="o", color="0.2", linestyle="none", label="start"),
        Line2D([], [], marker="*", color="0.2", markersize=12, linestyle="none", label="goal"),
        Line2D([], [], marker="X", color="0.2", linestyle="none", label="planned subgoal (mean)"),
        Line2D([], [], marker="D", markerfacecolor="none", markeredgecolor="0.2", linestyle="none", label="oracle subgoal"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize="small")
    ax.set_title(f"planned subgoals, {env_id.removeprefix('sb3_ve/')} ({model.num_timesteps} steps)")
    fig.tight_layout()
    _save(fig, out)
    return fig


def _save(fig: Figure, out: str | Path | None) -> None:
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=120)


# ---------------------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """Command-line parser of ``python -m sb3_ve.plot``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_ve.plot", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True)
    curves = commands.add_parser("curves", help="learning curves from evaluations.csv (Fig. 4)")
    curves.add_argument("runs", nargs="+", help="run directories or folders containing them")
    curves.add_argument("--metric", default="success_random", help="column of evaluations.csv (default: success_random)")
    curves.add_argument("--title", default=None, help="figure title")
    curves.add_argument("--out", default="curves.png", help="PNG file to write")
    density = commands.add_parser("density", help="task density heat map from a saved VE replay buffer (Fig. 5)")
    density.add_argument("buffer", help="replay buffer .pkl (model.save_replay_buffer / --save-replay-buffer)")
    density.add_argument("--env", required=True, help="maze id the buffer was filled on")
    density.add_argument(
        "--state", type=float, nargs=2, default=None, metavar=("X", "Y"), help="xy of s (default: hardest-task start)"
    )
    density.add_argument("--resolution", type=int, default=120, help="grid points per axis")
    density.add_argument("--out", default="density.png", help="PNG file to write")
    subgoals = commands.add_parser("subgoals", help="planned subgoals of a VESAC model on sampled tasks (Fig. 13)")
    subgoals.add_argument("model", help="saved VESAC model (.zip)")
    subgoals.add_argument("--env", required=True, help="maze id the model was trained on")
    subgoals.add_argument("--n-tasks", type=int, default=8, help="number of sampled tasks")
    subgoals.add_argument("--seed", type=int, default=0, help="reset seed of the first task")
    subgoals.add_argument("--out", default="subgoals.png", help="PNG file to write")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """
    Entry point of ``python -m sb3_ve.plot``.

    :param argv: command line without the program name (default: ``sys.argv[1:]``)
    """
    import sb3_ve.envs  # noqa: F401  (registers the env ids)

    parser = build_parser()
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    try:
        if args.command == "curves":
            plot_learning_curves(args.runs, metric=args.metric, out=args.out, title=args.title)
        elif args.command == "density":
            plot_task_density(args.buffer, args.env, state_xy=args.state, out=args.out, resolution=args.resolution)
        else:
            plot_subgoals(args.model, args.env, n_tasks=args.n_tasks, seed=args.seed, out=args.out)
    except (ValueError, TypeError, FileNotFoundError) as error:  # bad input: the message names the fix, no PNG
        parser.exit(1, f"{parser.prog} {args.command}: error: {error}\n")
    print(f"Wrote {args.out}")


if __name__ == "__main__":
    main()
