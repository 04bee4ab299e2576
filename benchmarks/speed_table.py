"""
Render the speed tables of the README from the committed benchmark results.

Usage::

    python benchmarks/speed_table.py  # prints Markdown for README.md "Speed"
"""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def buffer_table(path: Path) -> str:
    rows = json.loads(path.read_text())["rows"]
    lines = [
        "| batch | candidates | HerReplayBuffer.sample | VE sample (mean) | one SAC step | (VE - HER) / SAC step |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['batch_size']} | {r['n_candidates']} | {r['her_sample_ms']:.2f} ms | {r['ve_sample_ms_mean']:.2f} ms | "
            f"{r['sac_step_ms']:.1f} ms | **{r['ve_overhead_over_her_in_sac_steps']:.2f}** |"
        )
    return "\n".join(lines)


def update_table(path: Path) -> str:
    rows = json.loads(path.read_text())["rows"]
    lines = [
        "| batch | subgoal candidates | SAC + HER step | VESAC step | ratio | VESAC breakdown (ms) |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        parts = ", ".join(f"{k} {v:.1f}" for k, v in r["vesac_breakdown_ms"].items())
        lines.append(
            f"| {r['batch_size']} | {r['n_subgoal_candidates']} | {r['sac_her_ms']:.1f} ms | {r['vesac_ms']:.1f} ms | "
            f"**{r['ratio']:.2f}x** | {parts} |"
        )
    return "\n".join(lines)


def main() -> None:
    print("Replay-buffer sampling (`benchmarks/buffer_speed.py`):\n")
    print(buffer_table(RESULTS / "buffer_speed.json"))
    print("\nGradient steps (`benchmarks/update_speed.py`):\n")
    print(update_table(RESULTS / "update_speed.json"))


if __name__ == "__main__":
    main()
