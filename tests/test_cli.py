"""Training and enjoy CLIs on RL Zoo (python -m sb3_ve.train / sb3_ve.enjoy) and the shipped hyperparameter files."""

from __future__ import annotations

import csv
import inspect
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

pytest.importorskip("rl_zoo3")

import rl_zoo3.exp_manager
import rl_zoo3.utils
from stable_baselines3 import SAC, HerReplayBuffer

import sb3_ve  # noqa: F401  (registers the env ids)
from sb3_ve import VESAC, VirtualExperienceReplayBuffer
from sb3_ve.enjoy import episodes_end_on_success, success_rate_note
from sb3_ve.enjoy import zoo_arguments as enjoy_arguments
from sb3_ve.envs.registration import MULTIWORLD_ANT_MAZES, multiworld_ant_maze_id
from sb3_ve.train import ZOO_DEFAULT_NOTES, annotate_zoo_help, zoo_arguments
from sb3_ve.zoo import HYPERPARAMS_DIR, has_option, register_zoo

ENV = "sb3_ve/PointMaze-U-v0"
RUN_NAME = "sb3_ve-PointMaze-U-v0"
#: tiny budget: 50-step episodes, small networks and batches
TINY = [
    "-n",
    "600",
    "--seed",
    "0",
    "--env-kwargs",
    "max_episode_steps:50",
    "--goal-eval-freq",
    "300",
    "--goal-eval-episodes",
    "2",
    "--goal-eval-hardest-episodes",
    "1",
]
TINY_HYPERPARAMS = ["batch_size:32", "learning_starts:150", "buffer_size:5000", "policy_kwargs:dict(net_arch=[32, 32])"]
VESAC_HYPERPARAMS = [
    "policy_kwargs:dict(net_arch=[32, 32], subgoal_net_arch=[32, 32])",  # replaces TINY_HYPERPARAMS' policy_kwargs
    "n_subgoal_samples:2",
    "replay_buffer_kwargs:dict(n_candidates=8, density_batch_size=64, density_warmup_updates=5)",
]
#: keys RL Zoo takes out of an entry before building the model
ZOO_KEYS = {"n_timesteps", "policy", "env_kwargs", "monitor_kwargs", "normalize", "n_envs", "env_wrapper", "callback"}


def _run(module: str, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    process = subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=timeout, check=False
    )
    assert process.returncode == 0, f"{module} failed:\n{process.stdout[-3000:]}\n{process.stderr[-3000:]}"
    return process


@pytest.fixture(scope="module")
def vesac_run(tmp_path_factory) -> Path:
    """A tiny VESAC run through ``python -m sb3_ve.train`` (run directory)."""
    folder = tmp_path_factory.mktemp("logs")
    _run(
        "sb3_ve.train",
        "--algo",
        "vesac",
        "--env",
        ENV,
        "-f",
        str(folder),
        *TINY,
        "--save-replay-buffer",
        "--no-progress-bar",
        "--hyperparams",
        *TINY_HYPERPARAMS,
        *VESAC_HYPERPARAMS,
    )
    return folder / "vesac" / f"{RUN_NAME}_1"


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


# ---------------------------------------------------------------------------------------------- hyperparameter files
PIXEL_ID = "sb3_ve/PixelPush-v0"


def _expected_env_ids() -> set[str]:
    ids = {"sb3_ve/Reacher7DoF-v0", "FetchReach-v4", PIXEL_ID}
    for agent in ("PointMaze", "AntMaze"):
        for goal in ("", "-FullState"):
            ids |= {f"sb3_ve/{agent}-{maze}{goal}-v0" for maze in ("U", "S", "W", "Pi")}
            ids.add(f"sb3_ve/{agent}-U{goal}-Constrained-v0")
    # the point mass at 5 simulation steps per env step, with the big mazes and their stitching split
    for goal in ("", "-FullState"):
        ids |= {f"sb3_ve/PointMaze-{maze}{goal}-v1" for maze in ("U", "S", "W", "Pi", "Large", "Giant")}
        ids |= {f"sb3_ve/PointMaze-{maze}{goal}-Stitch-v1" for maze in ("Large", "Giant")}
        ids.add(f"sb3_ve/PointMaze-U{goal}-Constrained-v1")
    return ids | MULTIWORLD_ANT_TRAINING_IDS


# the authors' own Ant mazes: full-state goals without "FullState" in the id, -XY for xy goals
MULTIWORLD_ANT_TRAINING_IDS = {
    multiworld_ant_maze_id(maze, goal) for maze in MULTIWORLD_ANT_MAZES for goal in ("full_state", "xy")
}


def _full_state(env_id: str) -> bool:
    return "FullState" in env_id or (env_id in MULTIWORLD_ANT_TRAINING_IDS and "-XY" not in env_id)


@pytest.mark.parametrize(
    ("algo", "algo_class", "buffer_class"), [("vesac", VESAC, VirtualExperienceReplayBuffer), ("sac", SAC, HerReplayBuffer)]
)
def test_hyperparameter_files(algo, algo_class, buffer_class):
    """Both files cover every trainable env id with valid constructor keys and the paper's Table 1 values."""
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text())
    assert set(entries) == _expected_env_ids()
    constructor = set(inspect.signature(algo_class.__init__).parameters)
    buffer_args = set(inspect.signature(buffer_class.__init__).parameters)
    for env_id, entry in entries.items():
        assert env_id in gym.registry, env_id
        assert set(entry) - ZOO_KEYS <= constructor, (env_id, set(entry) - ZOO_KEYS - constructor)
        if env_id == PIXEL_ID:
            # image goals need the VE buffer's paired goal states, also for the SAC + HER baseline
            assert entry["replay_buffer_class"] == "VirtualExperienceReplayBuffer"
            assert entry["replay_buffer_kwargs"]["virtual_fraction"] == (0.4 if algo == "vesac" else 0.0)
            assert (entry["learning_rate"], entry["gamma"], entry["tau"]) == (1e-3, 0.99, 0.005)
            continue
        assert set(entry["replay_buffer_kwargs"]) <= buffer_args
        assert entry["replay_buffer_class"] == buffer_class.__name__
        # tau: the paper's 5e-3, but 0.02 on the point mazes (planner-u and planner-s measured it, for both algorithms)
        tau = 0.02 if "PointMaze" in env_id else 0.005
        assert (entry["learning_rate"], entry["gamma"], entry["tau"], entry["buffer_size"]) == (1e-3, 0.99, tau, 1_000_000)
        assert entry["policy_kwargs"]["net_arch"] == [256, 256]
        if algo == "vesac":
            assert (entry["policy_kwargs"]["subgoal_learning_rate"], entry["imitation_coef"]) == (1e-4, 0.1)
            assert entry["replay_buffer_kwargs"]["virtual_fraction"] == 0.4
            assert entry["replay_buffer_kwargs"].get("task_feature_indices") == ([0, 1] if _full_state(env_id) else None)
    # every batch size below the paper's says so beside the value
    for line in path.read_text().splitlines():
        if line.strip().startswith("batch_size:"):
            assert "CPU" in line, line


def test_pixel_entries_build_and_train():
    """The PixelPush entries resolve in RL Zoo's namespace (the extractor string of sac.yml) and train a few steps."""
    register_zoo()
    for algo, algo_class in (("vesac", VESAC), ("sac", SAC)):
        entry = dict(yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())[PIXEL_ID])
        policy_kwargs = entry["policy_kwargs"]
        if isinstance(policy_kwargs, str):
            policy_kwargs = eval(policy_kwargs, vars(rl_zoo3.exp_manager))  # as RL Zoo's ExperimentManager does
        kwargs = {key: value for key, value in entry.items() if key not in ZOO_KEYS | {"policy_kwargs"}}
        kwargs.update(buffer_size=500, learning_starts=110, batch_size=8, replay_buffer_class=VirtualExperienceReplayBuffer)
        if algo == "vesac":
            kwargs["replay_buffer_kwargs"] = dict(kwargs["replay_buffer_kwargs"], density_batch_size=16)
        env = gym.make(PIXEL_ID, **entry["env_kwargs"])
        model = algo_class(entry["policy"], env, policy_kwargs=policy_kwargs, seed=0, **kwargs)
        model.learn(130)
        assert type(model.policy.actor.features_extractor).__name__ == "ImageGoalExtractor"
        env.close()


def test_register_zoo_resolves_buffer_names():
    """vesac is an RL Zoo algorithm and the YAML buffer strings resolve in RL Zoo's namespace (idempotently)."""
    register_zoo()
    register_zoo()
    assert rl_zoo3.utils.ALGOS["vesac"] is VESAC
    assert rl_zoo3.utils.ALGOS["sac"] is SAC
    namespace = vars(rl_zoo3.exp_manager)
    assert eval("VirtualExperienceReplayBuffer", namespace) is VirtualExperienceReplayBuffer
    assert eval("HerReplayBuffer", namespace) is HerReplayBuffer


def test_zoo_arguments_defaults():
    """sb3-ve's defaults are added only where the command line leaves them out."""
    args = zoo_arguments([])
    assert args[args.index("--algo") + 1] == "vesac" and args[args.index("--env") + 1] == ENV
    assert args[args.index("--num-threads") + 1] == "1" and args[args.index("--eval-freq") + 1] == "-1"
    assert args[args.index("--conf-file") + 1] == str(HYPERPARAMS_DIR / "vesac.yml") and "--progress" in args
    args = zoo_arguments(["--algo", "sac", "--num-threads=2", "-conf", "my.yml", "-P"], progress_bar=True)
    assert args.count("--num-threads=2") == 1 and "--num-threads" not in args and has_option(args, "--num-threads")
    assert "--conf-file" not in args and args.count("-P") == 1 and "--progress" not in args
    assert zoo_arguments(["--algo", "ppo"]).count("--conf-file") == 0  # no sb3-ve file: RL Zoo's own
    assert "--progress" not in zoo_arguments([], progress_bar=False)


# ---------------------------------------------------------------------------------------------- training and enjoy
def test_train_vesac_writes_one_run_directory(vesac_run):
    """Model, config, VE buffer, goal evaluations, SB3 CSV and tensorboard logs all land in the run directory."""
    assert (vesac_run / f"{RUN_NAME}.zip").is_file()
    assert (vesac_run / "replay_buffer.pkl").is_file()
    config = yaml.load((vesac_run / RUN_NAME / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["replay_buffer_class"] == "VirtualExperienceReplayBuffer" and config["batch_size"] == 32
    args = yaml.load((vesac_run / RUN_NAME / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert args["num_threads"] == 1 and args["algo"] == "vesac"
    assert "sb3_ve.train" in (vesac_run / RUN_NAME / "command.txt").read_text()
    rows = _rows(vesac_run / "evaluations.csv")
    assert [int(float(row["timesteps"])) for row in rows] == [300, 600]
    assert list(rows[0]) == [
        "timesteps",
        "time_elapsed",
        "train_time_s",
        "success_random",
        "final_distance_random",
        "success_hardest",
        "final_distance_hardest",
        "subgoal_mse",
        "subgoal_mse_midpoint",
    ]
    for row in rows:
        assert 0.0 <= float(row["success_random"]) <= 1.0 and float(row["final_distance_random"]) >= 0.0
        assert float(row["subgoal_mse"]) >= 0.0
    progress = _rows(vesac_run / "progress.csv")
    for key in ("eval/success_random", "eval/success_hardest", "eval/subgoal_mse", "train/subgoal_loss", "train/density_loss"):
        assert key in progress[0], key
    assert list(vesac_run.glob("events.out.tfevents.*"))
    (monitor,) = vesac_run.glob("*monitor.csv")  # RL Zoo's Monitor file, with the success column
    assert "is_success" in monitor.read_text().splitlines()[1]


def test_enjoy_ends_episodes_on_success_for_sb3_ve_envs():
    """enjoy's default terminate_on_success:True goes first into the user's --env-kwargs (whose own keys win)."""
    assert enjoy_arguments([])[-2:] == ["--env-kwargs", "terminate_on_success:True"]
    args = enjoy_arguments(["--env-kwargs", "max_episode_steps:50", "-n", "10"])
    assert args[:4] == ["--env-kwargs", "terminate_on_success:True", "max_episode_steps:50", "-n"]
    assert episodes_end_on_success(args) is True
    args = enjoy_arguments(["--env-kwargs=max_episode_steps:50"])
    assert args[:3] == ["--env-kwargs", "terminate_on_success:True", "max_episode_steps:50"]
    args = enjoy_arguments(["--env-kwargs", "terminate_on_success:False"])
    assert args.count("terminate_on_success:True") == 0 and episodes_end_on_success(args) is False
    args = enjoy_arguments(["--env", "FetchReach-v4"])  # not an sb3-ve env: RL Zoo's behaviour
    assert "--env-kwargs" not in args and episodes_end_on_success(args) is None
    assert "at the first success here" in success_rate_note(enjoy_arguments([]))
    assert "counts as a failure" in success_rate_note(args)


def test_enjoy_loads_the_vesac_run(vesac_run):
    """python -m sb3_ve.enjoy finds the run with RL Zoo's conventions and reports a success rate, and what it counts."""
    process = _run(
        "sb3_ve.enjoy",
        "--algo",
        "vesac",
        "--env",
        ENV,
        "-f",
        str(vesac_run.parents[1]),
        "--exp-id",
        "1",
        "-n",
        "110",
        "--no-render",
        "--env-kwargs",
        "max_episode_steps:50",
    )
    out = process.stdout
    assert "Success rate" in out and "at the first success here" in out.strip().splitlines()[-1], out[-2000:]
    # episodes end at the first success: a success rate of r over n episodes, the short ones among them
    lengths = [int(line.split()[-1]) for line in out.splitlines() if line.startswith("Episode Length")]
    rate = float(out.split("Success rate: ")[1].split("%")[0]) / 100
    assert lengths and max(lengths) <= 50
    assert sum(length < 50 for length in lengths) <= round(rate * len(lengths))


def test_train_sac_her_baseline(tmp_path):
    """--algo sac trains the SAC + HerReplayBuffer baseline from sb3-ve's sac.yml, with the progress bar on."""
    _run("sb3_ve.train", "--algo", "sac", "--env", ENV, "-f", str(tmp_path), *TINY, "--hyperparams", *TINY_HYPERPARAMS)
    run = tmp_path / "sac" / f"{RUN_NAME}_1"
    config = yaml.load((run / RUN_NAME / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["replay_buffer_class"] == "HerReplayBuffer"
    assert (run / f"{RUN_NAME}.zip").is_file()
    rows = _rows(run / "evaluations.csv")
    assert len(rows) == 2 and "subgoal_mse" not in rows[0]


def test_train_help_explains_progress_and_the_changed_defaults():
    """--help lists sb3-ve's options, then RL Zoo's, with a note under -P/--progress (on already) and the changed defaults."""
    process = _run("sb3_ve.train", "--help", timeout=120)
    lines = process.stdout.splitlines()
    assert any("--no-progress-bar" in line for line in lines[:15])  # sb3-ve's options first
    (algo,) = [line for line in lines if line.startswith("  --algo {")]  # RL Zoo's choices, with sb3-ve's algorithms
    assert {"vesac", "ris", "gcsl", "sac"} <= set(algo.split()[1].strip("{}").split(","))
    (progress,) = [i for i, line in enumerate(lines) if line.startswith("  -P, --progress")]
    assert lines[progress + 1].strip() == "[sb3_ve.train: on by default, no need to pass it; --no-progress-bar turns it off]"
    for option, note in ZOO_DEFAULT_NOTES.items():
        assert sum(line.strip() == note for line in lines) == 1, option
    assert annotate_zoo_help(
        "options:\n  --env ENV             environment ID\n  --seed SEED  seed\n  --num-threads NUM_THREADS\n"
        + " " * 24
        + "Number of threads\n",
        {"--env": "[env note]", "--num-threads": "[threads note]"},
    ).splitlines() == [
        "options:",
        "  --env ENV             environment ID",
        " " * 24 + "[env note]",
        "  --seed SEED  seed",
        "  --num-threads NUM_THREADS",
        " " * 24 + "Number of threads",
        " " * 24 + "[threads note]",
    ]


def test_train_rejects_bad_episode_counts():
    """A non-positive evaluation budget is refused with argparse's error."""
    process = subprocess.run(
        [sys.executable, "-m", "sb3_ve.train", "--goal-eval-episodes", "0"], capture_output=True, text=True, timeout=120
    )
    assert process.returncode == 2 and "--goal-eval-*-episodes must be >= 1" in process.stderr
