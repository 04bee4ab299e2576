"""The examples run end to end (tiny budgets) and write what they promise."""

import json
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_train_vesac_pointmaze(tmp_path):
    """The README's main job trains, saves model + replay buffer and writes an evaluation."""
    out = tmp_path / "run"
    subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "train_vesac_pointmaze.py"),
            "--timesteps",
            "1100",
            "--eval-episodes",
            "2",
            "--out",
            str(out),
            "--no-progress-bar",
        ],
        check=True,
        timeout=600,
    )
    result = json.loads((out / "evaluation.json").read_text())
    assert result["timesteps"] == 1100
    assert 0.0 <= result["success_rate_random_tasks"] <= 1.0
    assert (out / "model.zip").exists() and (out / "replay_buffer.pkl").exists()
