"""
Checks of the replay buffer's arguments at construction: counts, shares of a batch, options, and the arguments
that sb3-ve 0.2 removed, each refused with an error that names it.
"""

from __future__ import annotations

from typing import Any

from sb3_ve.buffers.relabeling import RELABEL_DONES

VIRTUAL_GOAL_SELECTIONS = ("density", "uniform")
# Counts checked at construction: name -> (minimum, meaning)
_COUNTS = {
    "buffer_size": (1, "the transitions the buffer holds"),
    "n_envs": (1, "the parallel envs"),
    "n_sampled_goal": (1, "HER's relabeled rows per real row"),
    "n_candidates": (1, "the candidate goals per scored virtual row"),
    "density_fifo_size": (1, "the capacity of B_l, the FIFO of recently trained tasks"),
    "density_train_freq": (1, "sample() calls per flow gradient step"),
    "density_batch_size": (1, "rows per flow training batch"),
    "density_warmup_updates": (0, "flow updates before its scores are used"),
}
#: Arguments that sb3-ve 0.2 removed, and why
REMOVED_ARGUMENTS = {
    "density_gradient_steps": "the task-density flow takes one gradient step per training round (every "
    "density_train_freq sample() calls), which is what every run used; to train it more often, lower density_train_freq",
}


def removed_argument_message(name: str, value: Any) -> str | None:
    """Why the buffer refuses ``name`` if sb3-ve 0.2 removed it (:data:`REMOVED_ARGUMENTS`); None for any other name."""
    if name in REMOVED_ARGUMENTS:
        return f"VirtualExperienceReplayBuffer: {name} was removed in sb3-ve 0.2: {REMOVED_ARGUMENTS[name]}."
    return None


def refuse_removed(removed: dict[str, Any]) -> None:
    """Refuse the keyword arguments the buffer does not take, with the reason for those sb3-ve 0.2 removed."""
    for name, value in removed.items():
        message = removed_argument_message(name, value)
        if message is not None:
            raise TypeError(message)
    if removed:
        raise TypeError(f"VirtualExperienceReplayBuffer got unexpected keyword argument(s) {sorted(removed)}.")


def check_counts(**counts: Any) -> None:
    """Refuse a count of :data:`_COUNTS` that is not an integer of at least its minimum, naming it and its meaning."""
    for name, value in counts.items():
        minimum, meaning = _COUNTS[name]
        try:
            integral = not isinstance(value, bool) and int(value) == value
        except (TypeError, ValueError, OverflowError):
            integral = False
        if not integral or value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, an integer ({meaning}), got {value!r}.")


def check_options(
    virtual_goal_selection: str,
    relabel_dones: str,
    n_steps: int,
    gamma: float,
    density_scored_fraction: float,
    density_learning_rate: float,
) -> None:
    """Refuse an unknown option or an out-of-range setting of the buffer, naming it."""
    if virtual_goal_selection not in VIRTUAL_GOAL_SELECTIONS:
        raise ValueError(f"virtual_goal_selection must be one of {VIRTUAL_GOAL_SELECTIONS}, got {virtual_goal_selection!r}.")
    if relabel_dones not in RELABEL_DONES:
        raise ValueError(f"relabel_dones must be one of {RELABEL_DONES}, got {relabel_dones!r}.")
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1 (steps of the n-step return), got {n_steps!r}.")
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1] (the algorithm's discount), got {gamma!r}.")
    if not 0.0 <= density_scored_fraction <= 1.0:
        raise ValueError(
            f"density_scored_fraction must be in [0, 1] (the share of virtual rows scored by the flow), "
            f"got {density_scored_fraction}."
        )
    if not density_learning_rate > 0:
        raise ValueError(f"density_learning_rate must be > 0 (the flow's Adam learning rate), got {density_learning_rate}.")


def batch_shares(virtual_fraction: float, actual_fraction: float | None, n_sampled_goal: int) -> float:
    """Validate the batch shares; return ``actual_fraction`` (HER's relabeled share minus the virtual one if None)."""
    if not 0.0 <= virtual_fraction <= 1.0:
        raise ValueError(
            f"virtual_fraction must be in [0, 1], got {virtual_fraction}: it is the share of each batch relabeled with "
            "virtual goals (the paper's default is 0.4)."
        )
    her_share = 1 - 1.0 / (n_sampled_goal + 1)
    if actual_fraction is None:
        if virtual_fraction > her_share + 1e-12:
            raise ValueError(
                f"virtual_fraction={virtual_fraction} exceeds the relabeled share {her_share:.3f} set by "
                f"n_sampled_goal={n_sampled_goal} (actual_fraction=None means actual = {her_share:.3f} - virtual). "
                f"Lower virtual_fraction to at most {her_share:.3f}, raise n_sampled_goal, or pass actual_fraction "
                f"explicitly, between 0 and 1 - virtual_fraction = {1 - virtual_fraction:.3f} (the real rows take the rest)."
            )
        return max(her_share - virtual_fraction, 0.0)
    if not 0.0 <= actual_fraction <= 1.0:
        raise ValueError(
            f"actual_fraction must be in [0, 1], got {actual_fraction}: pass a share between 0 and "
            f"1 - virtual_fraction = {1 - virtual_fraction:.3f}, or None for HER's relabeled share minus virtual_fraction."
        )
    if actual_fraction + virtual_fraction > 1.0 + 1e-9:
        raise ValueError(
            f"actual_fraction + virtual_fraction = {actual_fraction + virtual_fraction} > 1: they are shares of one "
            f"batch, and the real (original-goal) rows take the rest. Pass actual_fraction at most "
            f"1 - virtual_fraction = {1 - virtual_fraction:.3f}, or lower virtual_fraction."
        )
    return float(actual_fraction)
