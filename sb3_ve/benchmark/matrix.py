"""
The matrix of a suite: one :class:`RunSpec` per (env, method, seed), self-contained, and
:func:`build_matrix`, which makes them from a :class:`~sb3_ve.benchmark.suites.Suite` (its envs, each env's
methods and each cell's seeds, budgets, evaluation schedule and stop rules) and each method's
hyperparameters: the shipped file's entry of its algorithm, then the suite's overrides, then the method's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from sb3_ve.benchmark.suites import METHODS, Suite, check_names, env_slug, load_hyperparams, merge


@dataclass(frozen=True)
class RunSpec:
    """
    One run of a matrix, self-contained (a Ray worker needs nothing else).

    :param suite: suite name
    :param method: method name
    :param algo: RL Zoo algorithm
    :param env: env id
    :param seed: seed
    :param timesteps: training steps
    :param hyperparams: the run's complete hyperparameter entry (RL Zoo format)
    :param eval_freq: goal evaluation frequency
    :param eval_episodes: evaluation episodes per task
    :param stop_rule: early-stop rule (``{"metric", "threshold", "evaluations"}``) or None
    :param suite_version: version of the suite definition
    """

    suite: str
    method: str
    algo: str
    env: str
    seed: int
    timesteps: int
    hyperparams: dict[str, Any]
    eval_freq: int
    eval_episodes: dict[str, int]
    stop_rule: dict[str, Any] | None = None
    suite_version: int = 1

    @property
    def key(self) -> str:
        """Relative folder of the run in the suite directory: ``runs/<env>/<method>/seed_<seed>``."""
        return f"runs/{env_slug(self.env)}/{self.method}/seed_{self.seed}"


def build_matrix(
    suite: Suite,
    methods: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    timesteps: int | None = None,
    within_suite: bool = False,
) -> list[RunSpec]:
    """
    The runs of a suite (or of a selection of it).

    :param suite: the suite
    :param methods: method names (default: each env's methods of the suite)
    :param envs: env ids (default: the suite's); others need entries in the methods' hyperparameter files
    :param seeds: seeds (default: each cell's seeds of the suite)
    :param timesteps: training steps of every run (default: the suite's per-env budgets)
    :param within_suite: only cells of the suite's own matrix (for ``--save-results``): ``methods``,
        ``envs`` and ``seeds`` then select among the suite's cells and names outside them are refused;
        otherwise ``methods`` run on every selected env and ``seeds`` replace every cell's seeds
    :return: one :class:`RunSpec` per (env, method, seed)
    :raises ValueError: for unknown methods, envs without hyperparameters, a non-positive budget, or
        (``within_suite``) a selection outside the suite
    """
    import gymnasium as gym

    import sb3_ve.envs  # noqa: F401  (registers the env ids)

    envs = tuple(envs or suite.envs)
    if methods is not None:
        check_names(methods)
    unregistered = [env for env in envs if env not in gym.registry]
    if unregistered:
        hints = [f"sb3_ve/{env}" for env in unregistered if f"sb3_ve/{env}" in gym.registry]
        hint = f" Did you mean {', '.join(hints)}? sb3-ve's ids carry the sb3_ve/ namespace." if hints else ""
        raise ValueError(
            f"Unknown env id(s) {unregistered}: register them (sb3-ve ids are registered by `import sb3_ve`).{hint}"
        )
    if seeds is not None and not seeds:
        raise ValueError("The matrix needs at least one seed.")
    if timesteps is not None and timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps}.")
    if within_suite:
        outside = [env for env in envs if env not in suite.envs]
        if outside:
            raise ValueError(f"Suite {suite.name!r} has no env(s) {outside}: its envs are {list(suite.envs)}.")
    cells: list[tuple[str, str, tuple[int, ...]]] = []
    for env in envs:
        own = suite.methods_of(env) if env in suite.envs else suite.methods
        if methods is None:
            chosen = own
        elif within_suite:
            chosen = tuple(name for name in methods if name in own)
        else:
            chosen = tuple(methods)
        for name in chosen:
            own_seeds = suite.seeds_of(env, name)
            if seeds is None:
                cell_seeds = own_seeds
            elif within_suite:
                cell_seeds = tuple(seed for seed in seeds if seed in own_seeds)
            else:
                cell_seeds = tuple(seeds)
            if cell_seeds:
                cells.append((env, name, cell_seeds))
    if within_suite:
        unused_methods = sorted(set(methods or ()) - {name for _, name, _ in cells})
        unused_seeds = sorted(set(seeds or ()) - {seed for *_, cell_seeds in cells for seed in cell_seeds})
        if unused_methods or unused_seeds or not cells:
            matrix = "; ".join(f"{env}: {name} seeds {list(s)}" for env, name, s in suite.cells())
            raise ValueError(
                f"The selection (envs {list(envs)}, methods {methods}, seeds {seeds}) is not part of suite "
                f"{suite.name!r} (unused: methods {unused_methods}, seeds {unused_seeds}); --save-results only fills "
                f"the suite's own matrix: {matrix}."
            )
    specs = []
    for env, name, cell_seeds in cells:
        budget = timesteps if timesteps is not None else suite.timesteps.get(env)
        if budget is None:
            raise ValueError(f"Suite {suite.name!r} has no budget for {env!r}: pass --timesteps.")
        method = METHODS[name]
        hyperparams = load_hyperparams(method.algo, env)
        for scope in ("all", method.algo):
            hyperparams = merge(hyperparams, suite.hyperparams.get(scope, {}))
        hyperparams = merge(hyperparams, method.hyperparams)
        hyperparams["n_timesteps"] = int(budget)
        rule = suite.stop_when.get(env)
        for seed in cell_seeds:
            specs.append(
                RunSpec(
                    suite.name,
                    name,
                    method.algo,
                    env,
                    int(seed),
                    int(budget),
                    hyperparams,
                    suite.eval_freq_of(env),
                    dict(suite.eval_episodes),
                    None if rule is None else asdict(rule),
                    suite.version,
                )
            )
    return specs
