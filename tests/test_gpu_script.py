"""benchmarks/gpu.sh, the GPU path: its syntax, its refusal without CUDA, and its DEVICE=cpu dry run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

pytest.importorskip("rl_zoo3")

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "gpu.sh"
pytestmark = pytest.mark.skipif(
    shutil.which("bash") is None or shutil.which("timeout") is None, reason="needs bash and timeout"
)


def _env(**extra: str) -> dict[str, str]:
    return dict(os.environ, PYTHON=sys.executable, **extra)


def test_gpu_script_syntax_and_refusal_without_cuda(tmp_path):
    """bash -n accepts it; with DEVICE=cuda on a machine without CUDA it stops at once and says why."""
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)
    assert os.access(SCRIPT, os.X_OK)
    if th.cuda.is_available():
        pytest.skip("this machine has CUDA: the refusal cannot be shown")
    process = subprocess.run(
        ["bash", str(SCRIPT), str(tmp_path / "out")], env=_env(DEVICE="cuda"), capture_output=True, text=True, check=False
    )
    assert process.returncode == 2 and "torch sees no CUDA device" in process.stderr and "DEVICE=cpu" in process.stderr


def test_gpu_script_dry_run_on_the_cpu(tmp_path):
    """DEVICE=cpu runs every step at toy sizes and writes the commit, the step statuses and the timings."""
    out = tmp_path / "gpu"
    process = subprocess.run(
        ["bash", str(SCRIPT), str(out)], env=_env(DEVICE="cpu"), capture_output=True, text=True, check=False
    )
    assert process.returncode == 0, process.stdout[-3000:] + process.stderr[-3000:]
    git = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=False)
    commit = git.stdout.strip() if git.returncode == 0 else "unknown"  # an unpacked sdist has no commit
    assert (out / "commit.txt").read_text().split()[0] == commit
    summary = json.loads((out / "summary.json").read_text())
    assert summary["commit"] == commit and summary["device"] == "cpu"
    assert set(summary["steps"]) == {"tests", "update_speed", "antmaze"} and all(s["ok"] for s in summary["steps"].values())
    assert "4 passed" in (out / "test_cuda.log").read_text()  # test_cuda.py's tests, run on the CPU
    speed = json.loads((out / "update_speed.json").read_text())
    assert speed["device"] == "cpu" and speed["rows"][0]["batch_size"] == 32 and speed["rows"][0]["vesac_ms"] > 0
    timings = json.loads((out / "antmaze_timings.json").read_text())
    assert timings["env"] == "sb3_ve/AntULong-v0"  # the authors' U maze, by default
    assert timings["timesteps_reached"] == 300 and timings["stopped_by_time_limit"] is False
    assert 0 < timings["train_time_s_at_last_evaluation"] < timings["wall_s"] + 1
    assert [row["timesteps"] for row in timings["evaluations"]] == [150.0, 300.0]
    assert (out / "antmaze_evaluations.csv").is_file()
    assert not list(out.rglob("*.zip")) and not list(out.rglob("events.out.tfevents*"))  # the heavy files stay out
