"""
Methods, suites and their budgets: what a benchmark runs.

A :class:`Suite` is a matrix env x method x seed with a training budget per env, an evaluation
schedule, the metrics it reports and, optionally, an early-stop rule per env (:class:`StopRule`).
Methods (:class:`Method`) are an RL Zoo algorithm with its shipped hyperparameter file entry plus overrides.
``python -m sb3_ve.benchmark --list`` prints every suite and method (:func:`describe_suite`).

Suite versions: a suite's :attr:`Suite.version` changes whenever its definition changes in a way that
makes old results incomparable (budgets, methods, seeds, evaluation). Results record the version
they were made with; the runner refuses to mix versions in one folder, and superseded committed
results live under ``benchmarks/results/archive/<suite>-v<version>/``, whose runs keep their complete
settings in their ``result.json`` (methods that no current suite runs are not in :data:`METHODS`). The
versions of each suite are listed in the guide's "Benchmarks" page.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sb3_ve.utils import extra_install_hint

#: folder of the shipped hyperparameter files
HYPERPARAMS_DIR = Path(__file__).resolve().parents[1] / "hyperparams"
#: success thresholds of the time to solve
SOLVE_THRESHOLDS = (0.5, 0.8)


@dataclass(frozen=True)
class Method:
    """
    A method of the benchmark: an algorithm with its hyperparameter file and overrides.

    :param name: method name (``--methods``)
    :param algo: RL Zoo algorithm (``sac``, ``vesac``, ``ris`` or ``gcsl``); its entries are read from ``<algo>.yml``
    :param hyperparams: overrides of the file's entry; mappings (``replay_buffer_kwargs``, ...) are merged key by key
    :param description: one line for ``--list`` and the table
    """

    name: str
    algo: str
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""


#: the methods, by name (``--methods``)
METHODS: dict[str, Method] = {
    method.name: method
    for method in (
        Method("sac_her", "sac", {}, "SB3 SAC + HerReplayBuffer (sac.yml)"),
        Method("ve", "vesac", {}, "VESAC: virtual goals, curriculum, subgoal imitation (vesac.yml)"),
        Method(
            "ve_uniform",
            "vesac",
            {"replay_buffer_kwargs": {"virtual_goal_selection": "uniform"}},
            "VESAC without the curriculum (uniform virtual goals)",
        ),
        Method(
            "ve_no_imitation",
            "vesac",
            {"imitation_coef": 0.0},
            "VESAC without imitation (imitation_coef=0): the VE buffer only",
        ),
        Method(
            "ve_oracle",
            "vesac",
            {"imitation_kwargs": {"subgoal_source": "oracle"}},
            "VESAC imitating the maze's oracle subgoals (paper Fig. 7): the upper bound of the planner",
        ),
        Method("ris", "ris", {}, "RIS (Chane-Sane et al., 2021) as a VESAC preset (ris.yml)"),
        # the planner's switches, each set back from VESAC's default (the planner suites)
        Method(
            "ve_random_candidates",
            "vesac",
            {"planner_kwargs": {"subgoal_candidates": "random"}},
            "VESAC with random buffer states as pi^h's only candidates (no trajectory candidates)",
        ),
        Method(
            "ve_mean_baseline",
            "vesac",
            {"planner_kwargs": {"subgoal_baseline": "mean"}},
            "VESAC with the paper's AWR baseline d(pi^h's mean)",
        ),
        Method(
            "ve_softmax",
            "vesac",
            {"planner_kwargs": {"subgoal_weighting": "softmax"}},
            "VESAC with the authors' AWR weights softmax(A / 0.1) (subgoal_weighting='softmax')",
        ),
        Method(
            "ve_laplace",
            "vesac",
            {"policy_kwargs": {"subgoal_distribution": "laplace"}},
            "VESAC with the authors' Laplace pi^h",
        ),
        Method(
            "ve_trajectory_only",
            "vesac",
            {"planner_kwargs": {"n_subgoal_candidates": 0}},
            "VESAC with the trajectory candidates alone, no random buffer states (a cheaper step)",
        ),
        Method(
            "ve_hindsight",
            "vesac",
            {"planner_kwargs": {"subgoal_objective": "hindsight"}},
            "VESAC whose pi^h regresses on travelled paths' temporal midpoints (no AWR)",
        ),
        Method(
            "ve_action_repeat4",
            "vesac",
            {"env_kwargs": {"action_repeat": 4, "max_episode_steps": 75}},
            "VESAC on the U maze with 4 simulation steps per env step (75-step episodes)",
        ),
        Method(
            "sac_her_action_repeat4",
            "sac",
            {"env_kwargs": {"action_repeat": 4, "max_episode_steps": 75}},
            "SB3 SAC + HerReplayBuffer on the same 4-step env (ve_action_repeat4's baseline: the horizon helps every critic)",
        ),
        # the critic's propagation rate: a 1-step target moves |V| about one step per 1/tau updates
        Method(
            "ve_tau02",
            "vesac",
            {"tau": 0.02},
            "VESAC with tau=0.02 (4x faster target critics, and prior: VESAC soft-updates both with tau)",
        ),
        Method("sac_her_tau02", "sac", {"tau": 0.02}, "SB3 SAC + HerReplayBuffer with tau=0.02 (ve_tau02's baseline)"),
        Method(
            "ve_critic_tau02",
            "vesac",
            {"tau": 0.02, "imitation_kwargs": {"prior_tau": 0.005}},
            "VESAC with tau=0.02 for the target critics only (prior_tau=5e-3: the prior as slow as by default)",
        ),
        Method(
            "ve_oracle_critic_tau02",
            "vesac",
            {"tau": 0.02, "imitation_kwargs": {"subgoal_source": "oracle", "prior_tau": 0.005}},
            "ve_oracle with tau=0.02 for the target critics only (prior_tau=5e-3): whether the oracle's slower start at "
            "tau=0.02 (pointmaze v3) comes from the 4x faster prior",
        ),
        Method(
            "ve_v01",
            "vesac",
            {
                "planner_kwargs": {
                    "subgoal_candidates": "random",
                    "n_subgoal_candidates": 4,
                    "subgoal_batch_size": None,
                    "subgoal_train_freq": 1,
                    "subgoal_weighting": "softmax",
                    "subgoal_baseline": "mean",
                },
                "n_subgoal_samples": 10,
                "replay_buffer_kwargs": {"n_candidates": 64, "density_scored_fraction": 1.0, "density_train_freq": 8},
            },
            "VESAC with sb3-ve 0.1's planner and costs: 4 random candidates, the paper's baseline and softmax weights, "
            "the whole batch, 10 KL samples, 64 density candidates for every virtual row",
        ),
        Method("gcsl", "gcsl", {}, "GCSL (Ghosh et al., 2021): iterated hindsight behaviour cloning (gcsl.yml)"),
    )
}


@dataclass(frozen=True)
class StopRule:
    """
    Early stop of a run: training ends once ``metric`` has been ``>= threshold`` for ``evaluations``
    consecutive goal evaluations (``python -m sb3_ve.train --goal-eval-stop-*``).

    A stopped run's last evaluation is its final one; its time to solve is unaffected (the threshold
    was reached before it stopped).

    :param metric: a success column of ``evaluations.csv`` (``success_hardest``, ...)
    :param threshold: the value to reach
    :param evaluations: consecutive evaluations
    """

    metric: str = "success_hardest"
    threshold: float = 0.8
    evaluations: int = 2

    def __post_init__(self) -> None:
        if not self.metric.startswith("success_"):
            raise ValueError(f"StopRule.metric must be a success column (success_<task>), got {self.metric!r}.")
        if self.evaluations < 1:
            raise ValueError(f"StopRule.evaluations must be >= 1, got {self.evaluations}.")

    def describe(self) -> str:
        """One line: ``stop once success_hardest >= 0.8 for 2 evaluations``."""
        return f"stop once {self.metric} >= {self.threshold:g} for {self.evaluations} evaluations in a row"


@dataclass(frozen=True)
class Suite:
    """
    A benchmark matrix and its budgets.

    :param name: suite name (``--suite``)
    :param description: one line for ``--list``
    :param envs: env ids
    :param methods: method names (:data:`METHODS`) of every env without an ``env_methods`` entry
    :param seeds: seeds of every (env, method) without a ``method_seeds`` entry
    :param timesteps: env id -> training steps (the suite's budgets)
    :param metrics: evaluation columns that are aggregated and plotted; the ``success_*`` ones also get
        a time to solve
    :param eval_freq: goal evaluation every this many steps
    :param eval_freqs: env id -> evaluation frequency, where it differs from ``eval_freq``
    :param eval_episodes: evaluation episodes per task (``random``, ``hardest``, ``cross_side``)
    :param hyperparams: algo (or ``"all"``) -> overrides for every run of the suite, merged like a method's
    :param env_methods: env id -> its methods, where they differ from ``methods``
    :param method_seeds: env id -> method -> seeds, where they differ from ``seeds``
    :param stop_when: env id -> early-stop rule of its runs (envs without one train their full budget)
    :param version: version of the definition (see the module docstring); results record it
    :param saveable: whether ``--save-results`` may commit its results (False for test suites)
    :param solve_thresholds: success rates whose first crossing is the time to solve
    :param ratios: (method, baseline) pairs whose time-to-solve ratio the aggregate reports
    :param report_steps: env steps whose evaluations the aggregate and the tables also report over seeds (success,
        the planner's subgoal error beside its midpoint baseline, training ms per env step), e.g. 10k and 20k for
        an ablation of early learning; empty: none. Reporting only: runs do not depend on it
    """

    name: str
    description: str
    envs: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    timesteps: Mapping[str, int]
    metrics: tuple[str, ...]
    eval_freq: int = 5_000
    eval_freqs: Mapping[str, int] = field(default_factory=dict)
    eval_episodes: Mapping[str, int] = field(default_factory=lambda: {"random": 100, "hardest": 10, "cross_side": 100})
    hyperparams: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    env_methods: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    method_seeds: Mapping[str, Mapping[str, tuple[int, ...]]] = field(default_factory=dict)
    stop_when: Mapping[str, StopRule] = field(default_factory=dict)
    version: int = 1
    saveable: bool = True
    solve_thresholds: tuple[float, ...] = SOLVE_THRESHOLDS
    ratios: tuple[tuple[str, str], ...] = (("ve", "sac_her"),)
    report_steps: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if any(not isinstance(step, int) or step <= 0 for step in self.report_steps):
            raise ValueError(f"Suite {self.name!r}: report_steps must be positive env step counts, got {self.report_steps}.")
        envs = set(self.envs)
        for name, mapping in (
            ("timesteps", self.timesteps),
            ("eval_freqs", self.eval_freqs),
            ("env_methods", self.env_methods),
            ("method_seeds", self.method_seeds),
            ("stop_when", self.stop_when),
        ):
            extra = sorted(set(mapping) - envs)
            if extra:
                raise ValueError(f"Suite {self.name!r}: {name} names env(s) {extra} that are not in its envs {sorted(envs)}.")
        for env, rule in self.stop_when.items():
            if rule.metric not in self.metrics:
                raise ValueError(
                    f"Suite {self.name!r}: the stop rule of {env} uses {rule.metric!r}, which is not one of its metrics "
                    f"{list(self.metrics)} (the evaluated success columns)."
                )
        for env, by_method in self.method_seeds.items():
            extra = sorted(set(by_method) - set(self.methods_of(env)))
            if extra:
                raise ValueError(f"Suite {self.name!r}: method_seeds of {env} names method(s) {extra} the env does not run.")

    def methods_of(self, env: str) -> tuple[str, ...]:
        """The methods the suite runs on ``env``."""
        return tuple(self.env_methods.get(env, self.methods))

    def seeds_of(self, env: str, method: str) -> tuple[int, ...]:
        """The seeds of a cell (env, method)."""
        return tuple(self.method_seeds.get(env, {}).get(method, self.seeds))

    def cells(self) -> list[tuple[str, str, tuple[int, ...]]]:
        """Every (env, method, seeds) of the suite's matrix."""
        return [(env, method, self.seeds_of(env, method)) for env in self.envs for method in self.methods_of(env)]

    def eval_freq_of(self, env: str) -> int:
        """Evaluation frequency on ``env``."""
        return int(self.eval_freqs.get(env, self.eval_freq))


_POINT_MAZES = tuple(f"sb3_ve/PointMaze-{maze}-v0" for maze in ("U", "S", "W", "Pi"))
_ALL_METHODS = ("sac_her", "ve", "ve_uniform", "ve_no_imitation", "ve_oracle", "ris", "gcsl")
_U = "sb3_ve/PointMaze-U-v0"
#: the planner suites' methods: VESAC, each planner switch set back, the oracle's upper bound, SAC + HER (also on the
#: 4-step env of ve_action_repeat4, whose shorter horizon helps any critic)
_PLANNER_METHODS = (
    "ve",
    "ve_random_candidates",
    "ve_mean_baseline",
    "ve_softmax",
    "ve_laplace",
    "ve_trajectory_only",
    "ve_hindsight",
    "ve_action_repeat4",
    "ve_v01",
    "ve_tau02",
    "ve_critic_tau02",
    "ve_oracle",
    "ve_oracle_critic_tau02",
    "sac_her",
    "sac_her_action_repeat4",
    "sac_her_tau02",
)
#: time-to-solve ratios the suites report: VE against each baseline, and against its oracle-subgoal upper bound
#: (how far the planner is from the oracle's subgoals)
_RATIOS = (("ve", "sac_her"), ("ve", "ris"), ("ve", "gcsl"), ("ve", "ve_oracle"))

#: Overrides of the benchmark suites (but ``smoke``): batch 128 and [128, 128] networks, to fit CPU budgets.
CPU_SCALE: dict[str, dict[str, Any]] = {
    "all": {"batch_size": 128, "policy_kwargs": {"net_arch": [128, 128]}},
    "vesac": {"policy_kwargs": {"subgoal_net_arch": [128, 128]}},
    "ris": {"policy_kwargs": {"subgoal_net_arch": [128, 128]}},
}

#: The CPU scale at the paper's tau=5e-3, which the planner suites keep (their committed cells ran with it, before the
#: point mazes' hyperparameter files took tau=0.02), so that each tau cell is a switch against the paper's rate.
PAPER_TAU_CPU_SCALE: dict[str, dict[str, Any]] = {**CPU_SCALE, "all": {**CPU_SCALE["all"], "tau": 0.005}}
#: the early stop of the long ``pointmaze`` budgets: hardest-task success >= 0.8 in 2 evaluations
HARDEST_SOLVED = StopRule("success_hardest", 0.8, 2)

#: the suites, by name (``--suite``; ``python -m sb3_ve.benchmark --list`` prints them)
SUITES: dict[str, Suite] = {
    suite.name: suite
    for suite in (
        Suite(
            "pointmaze",
            "point mass on U, S, W, Pi: random- and hardest-task success and time to solve",
            _POINT_MAZES,
            ("sac_her", "ve"),
            (0, 1, 2),
            {
                _U: 40_000,
                "sb3_ve/PointMaze-S-v0": 150_000,
                "sb3_ve/PointMaze-W-v0": 150_000,
                "sb3_ve/PointMaze-Pi-v0": 150_000,
            },
            ("success_random", "success_hardest"),
            eval_freq=10_000,
            eval_freqs={_U: 5_000},
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=CPU_SCALE,
            env_methods={_U: _ALL_METHODS},
            method_seeds={_U: {"sac_her": (0, 1, 2, 3, 4), "ve": (0, 1, 2, 3, 4)}},
            stop_when={env: HARDEST_SOLVED for env in _POINT_MAZES[1:]},
            version=3,
            report_steps=(10_000, 20_000),
            ratios=_RATIOS,
        ),
        Suite(
            "stitch-u",
            "constrained point-mass U (same-side training tasks): cross-side, random and hardest-task success",
            ("sb3_ve/PointMaze-U-Constrained-v0",),
            _ALL_METHODS,
            (0, 1, 2),
            {"sb3_ve/PointMaze-U-Constrained-v0": 40_000},
            ("success_cross_side", "success_random", "success_hardest"),
            eval_freq=5_000,
            hyperparams=CPU_SCALE,
            version=3,
            ratios=_RATIOS,
        ),
        Suite(
            "planner-u",
            "the subgoal planner's switches on the point-mass U maze: one switch set back per method",
            (_U,),
            _PLANNER_METHODS,
            (0, 1, 2),
            {_U: 20_000},
            ("success_hardest", "success_random"),
            eval_freq=5_000,
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=PAPER_TAU_CPU_SCALE,
            version=1,
            ratios=(
                ("ve", "sac_her"),
                ("ve", "ve_v01"),
                ("ve_action_repeat4", "sac_her_action_repeat4"),
                ("ve_tau02", "sac_her_tau02"),
            ),
            report_steps=(10_000, 20_000),
        ),
        Suite(
            "planner-s",
            "today's planner against sb3-ve 0.1's on the point-mass S maze, and tau=0.02 there",
            ("sb3_ve/PointMaze-S-v0",),
            ("ve", "ve_v01", "ve_tau02", "sac_her_tau02"),
            (0, 1, 2),
            {"sb3_ve/PointMaze-S-v0": 60_000},
            ("success_hardest", "success_random"),
            eval_freq=10_000,
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=PAPER_TAU_CPU_SCALE,
            version=1,
            ratios=(("ve", "ve_v01"), ("ve_tau02", "ve"), ("ve_tau02", "sac_her_tau02")),
            report_steps=(20_000, 40_000, 60_000),
        ),
        Suite(
            "antmaze-u",
            "AntMaze U with full-state goals: random- and hardest-task success",
            ("sb3_ve/AntMaze-U-FullState-v0",),
            ("ve", "sac_her"),
            (0,),
            {"sb3_ve/AntMaze-U-FullState-v0": 100_000},
            ("success_random", "success_hardest"),
            eval_freq=25_000,
            eval_episodes={"random": 50, "hardest": 10, "cross_side": 100},
            hyperparams=CPU_SCALE,
            version=2,
        ),
        Suite(
            "smoke",
            "tiny budget for tests: PointMaze U, 50-step episodes, tiny networks, 400 steps (never saved)",
            (_U,),
            ("sac_her", "ve"),
            (0, 1),
            {_U: 400},
            ("success_random", "success_hardest"),
            eval_freq=200,
            eval_episodes={"random": 3, "hardest": 2, "cross_side": 3},
            hyperparams={
                "all": {
                    "env_kwargs": {"max_episode_steps": 50},
                    "batch_size": 32,
                    "learning_starts": 150,
                    "buffer_size": 5_000,
                    "policy_kwargs": {"net_arch": [32, 32]},
                },
                "vesac": {
                    "policy_kwargs": {"subgoal_net_arch": [32, 32]},
                    "n_subgoal_samples": 2,
                    "replay_buffer_kwargs": {"n_candidates": 8, "density_batch_size": 64, "density_warmup_updates": 5},
                },
            },
            saveable=False,
        ),
    )
}


def get_suite(name: str) -> Suite:
    """
    A suite by name.

    :param name: a key of :data:`SUITES`
    :raises ValueError: for an unknown name
    """
    if name not in SUITES:
        raise ValueError(f"Unknown suite {name!r}: expected one of {sorted(SUITES)}.")
    return SUITES[name]


def env_slug(env_id: str) -> str:
    """
    Folder name of an env id (RL Zoo's: ``sb3_ve/PointMaze-U-v0`` -> ``sb3_ve-PointMaze-U-v0``).

    :param env_id: a gymnasium id
    """
    return env_id.replace("/", "-")


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """
    Hyperparameters ``base`` updated with ``overrides``; where both values are mappings, merged key by key.

    :param base: e.g. a hyperparameter file entry
    :param overrides: the values to set
    :return: a new dict (the inputs are left unchanged)
    """
    merged = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def load_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """
    The entry of an env in a shipped hyperparameter file.

    :param algo: ``vesac`` or ``sac``
    :param env_id: env id
    :raises ValueError: if the file or the entry does not exist
    """
    with extra_install_hint("sb3_ve.benchmark"):
        import yaml
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"sb3-ve ships no hyperparameter file for algo {algo!r} ({path}).")
    with open(path) as file:
        entries = yaml.safe_load(file)
    if env_id not in entries:
        raise ValueError(f"{path.name} has no entry for {env_id!r}; it has {sorted(entries)}.")
    return copy.deepcopy(entries[env_id])


def describe_suite(suite: Suite) -> str:
    """
    The ``--list`` text of a suite: per env its budget, evaluation frequency, methods with their seeds and stop rule.

    :param suite: the suite
    """
    lines = [f"{suite.name} (v{suite.version}): {suite.description}"]
    for env in suite.envs:
        cells = ", ".join(
            f"{method} x {len(suite.seeds_of(env, method))} (seeds {' '.join(map(str, suite.seeds_of(env, method)))})"
            for method in suite.methods_of(env)
        )
        rule = suite.stop_when.get(env)
        lines.append(
            f"  {env.removeprefix('sb3_ve/')}: {suite.timesteps[env]:,} steps, evaluation every {suite.eval_freq_of(env):,}; "
            f"{cells}" + (f"; {rule.describe()}" if rule else "")
        )
    return "\n".join(lines)


def check_names(methods: Sequence[str]) -> None:
    """
    Refuse unknown method names.

    :param methods: method names
    :raises ValueError: naming the unknown ones and the known ones
    """
    unknown = [name for name in methods if name not in METHODS]
    if unknown:
        raise ValueError(f"Unknown method(s) {unknown}: expected some of {sorted(METHODS)}.")
