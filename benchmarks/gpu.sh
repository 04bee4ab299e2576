#!/usr/bin/env bash
# The GPU checks, for a session with a CUDA machine for a few minutes (under 8 minutes in all):
#
#   1. the tests that need CUDA (tests/test_cuda.py: buffer tensors, density flow, subgoal candidates,
#      VESAC learning, save/load on cuda and onto the CPU), at most 2 minutes;
#   2. benchmarks/update_speed.py at batch 2048 on the device (ms per gradient step, VESAC vs SAC + HER),
#      at most 1.5 minutes;
#   3. a short VESAC training at the paper's scale (batch 2048, [256, 256] networks) on the authors' own U maze
#      (sb3_ve/AntULong-v0, full-state goals), stopped after 3.5 minutes at the latest (SIGINT: RL Zoo saves what
#      it has), with its timings.
#
# ANT_ENV picks the training id of step 3 (default sb3_ve/AntULong-v0; e.g. sb3_ve/AntMaze-U-FullState-v0 for
# gymnasium-robotics' geometry), ANT_STEPS its budget and ANT_TIMEOUT its time limit in seconds: the paper's Fig. 12
# checkpoint on U is ANT_STEPS=150000 ANT_TIMEOUT=36000 (hours, not minutes; evaluations every 5k steps).
#
# Usage: benchmarks/gpu.sh [OUT_DIR]      (default OUT_DIR: benchmarks/results/gpu)
#        DEVICE=cpu benchmarks/gpu.sh OUT  (dry run on a machine without a GPU: the same steps at toy sizes,
#                                           tests/test_gpu_script.py runs it)
#
# Writes into OUT_DIR: commit.txt (the commit and whether the tree was dirty), test_cuda.log,
# update_speed.json and update_speed.log, antmaze_timings.json, antmaze_evaluations.csv and antmaze_train.log,
# and summary.json (commit, device, GPU name, exit status and seconds of each step). Model, replay buffer and
# tensorboard files of the training stay in a temporary folder. Exits non-zero if a step failed (the later
# steps still run). PYTHON picks the interpreter (default: python).
set -uo pipefail

DEVICE="${DEVICE:-cuda}"
ANT_ENV="${ANT_ENV:-sb3_ve/AntULong-v0}"
PYTHON="${PYTHON:-python}"
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/benchmarks/results/gpu}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
cd "$ROOT" || exit 1
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

if [ "$DEVICE" = "cpu" ]; then  # toy sizes: checks the script, not the GPU
    TESTS_TIMEOUT=300 SPEED_TIMEOUT=300 TRAIN_TIMEOUT=300
    SPEED_ARGS=(--batch-sizes 32 --steps 2 --fill 300)
    TRAIN_STEPS=300 TRAIN_HYPERPARAMS=(batch_size:32 learning_starts:100 "policy_kwargs:dict(net_arch=[32, 32], subgoal_net_arch=[32, 32])"
        n_subgoal_samples:2 buffer_size:5000)
    EVAL_ARGS=(--goal-eval-freq 150 --goal-eval-episodes 1 --goal-eval-hardest-episodes 1 --env-kwargs max_episode_steps:50)
else
    TESTS_TIMEOUT=120 SPEED_TIMEOUT=90 TRAIN_TIMEOUT=210
    SPEED_ARGS=(--batch-sizes 2048 --steps 30 --fill 2000)
    TRAIN_STEPS=20000 TRAIN_HYPERPARAMS=(batch_size:2048 learning_starts:2000
        "policy_kwargs:dict(net_arch=[256, 256], subgoal_net_arch=[256, 256])")
    EVAL_ARGS=(--goal-eval-freq 5000 --goal-eval-episodes 10 --goal-eval-hardest-episodes 5)
    if ! "$PYTHON" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
        echo "benchmarks/gpu.sh: DEVICE=$DEVICE but torch sees no CUDA device; run it on a CUDA machine, or DEVICE=cpu for a dry run." >&2
        exit 2
    fi
fi
TRAIN_STEPS="${ANT_STEPS:-$TRAIN_STEPS}"
TRAIN_TIMEOUT="${ANT_TIMEOUT:-$TRAIN_TIMEOUT}"

COMMIT="$(git -C "$ROOT" rev-parse HEAD 2>/dev/null || echo unknown)"
DIRTY=false
if [ -n "$(git -C "$ROOT" status --porcelain 2>/dev/null)" ]; then DIRTY=true; fi
echo "$COMMIT dirty=$DIRTY" > "$OUT/commit.txt"
GPU="$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -n 1 || true)"
echo "benchmarks/gpu.sh: commit $COMMIT (dirty=$DIRTY), device $DEVICE ${GPU:+($GPU)}, outputs in $OUT"

STATUS_FILE="$OUT/.steps"
: > "$STATUS_FILE"
run_step() {  # name timeout command...: run, record the exit status and the seconds
    local name="$1" limit="$2"
    shift 2
    local start=$SECONDS
    echo "== $name (at most ${limit} s)"
    timeout -s INT -k 20 "$limit" "$@"
    local rc=$?
    echo "$name $rc $((SECONDS - start))" >> "$STATUS_FILE"
    echo "== $name: exit $rc after $((SECONDS - start)) s"
}

# 1. the CUDA tests (SB3_VE_TEST_DEVICE=cpu runs them on the CPU in the dry run)
run_step tests "$TESTS_TIMEOUT" env SB3_VE_TEST_DEVICE="$DEVICE" \
    "$PYTHON" -m pytest -q -p no:cacheprovider -rs tests/test_cuda.py > "$OUT/test_cuda.log" 2>&1

# 2. ms per gradient step on the device
run_step update_speed "$SPEED_TIMEOUT" "$PYTHON" benchmarks/update_speed.py "${SPEED_ARGS[@]}" --device "$DEVICE" \
    --out "$OUT/update_speed.json" > "$OUT/update_speed.log" 2>&1

# 3. AntMaze-U, full-state goals, at the paper's scale, with its timings
TRAIN_DIR="$(mktemp -d "${TMPDIR:-/tmp}/sb3_ve_gpu_XXXXXX")"
TRAIN_START=$SECONDS
run_step antmaze "$TRAIN_TIMEOUT" "$PYTHON" -m sb3_ve.train --algo vesac --env "$ANT_ENV" \
    -n "$TRAIN_STEPS" --seed 0 --device "$DEVICE" -f "$TRAIN_DIR" --no-progress-bar \
    --hyperparams "${TRAIN_HYPERPARAMS[@]}" "${EVAL_ARGS[@]}" > "$OUT/antmaze_train.log" 2>&1
TRAIN_WALL=$((SECONDS - TRAIN_START))

"$PYTHON" - "$OUT" "$TRAIN_DIR" "$TRAIN_WALL" "$TRAIN_STEPS" "$DEVICE" "$COMMIT" "$DIRTY" "$GPU" "$ANT_ENV" "${TRAIN_HYPERPARAMS[@]}" <<'EOF'
import csv
import json
import shutil
import sys
from pathlib import Path

out, train_dir, wall, steps, device, commit, dirty, gpu, env_id, *hyperparams = sys.argv[1:]
out = Path(out)
runs = sorted(Path(train_dir).glob("vesac/*_*"))
timings = {
    "env": env_id,
    "algo": "vesac",
    "device": device,
    "gpu": gpu or None,
    "hyperparams": hyperparams,
    "n_timesteps_asked": int(steps),
    "wall_s": float(wall),
    "commit": commit,
}
if runs:
    run = runs[0]
    evaluations = run / "evaluations.csv"
    if evaluations.is_file():
        shutil.copy(evaluations, out / "antmaze_evaluations.csv")
        with open(evaluations, newline="") as file:
            timings["evaluations"] = [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(file)]
    progress = run / "progress.csv"
    if progress.is_file():
        with open(progress, newline="") as file:
            rows = [row for row in csv.DictReader(file) if row.get("time/total_timesteps")]
        if rows:
            last = rows[-1]
            timings["timesteps_reached"] = int(float(last["time/total_timesteps"]))
            with_fps = [row for row in rows if row.get("time/fps")]
            timings["sb3_fps"] = float(with_fps[-1]["time/fps"]) if with_fps else None
            updates = [row for row in rows if row.get("train/n_updates")]
            timings["n_updates"] = int(float(updates[-1]["train/n_updates"])) if updates else None
    if timings.get("evaluations"):
        final = timings["evaluations"][-1]
        timings["train_time_s_at_last_evaluation"] = final.get("train_time_s")
        timings["timesteps_at_last_evaluation"] = final.get("timesteps")
        if final.get("train_time_s"):
            timings["env_steps_per_train_s"] = final["timesteps"] / final["train_time_s"]
    timings["stopped_by_time_limit"] = timings.get("timesteps_reached", 0) < int(steps)
(out / "antmaze_timings.json").write_text(json.dumps(timings, indent=2))

status = {}
for line in (out / ".steps").read_text().splitlines():
    name, rc, seconds = line.split()
    status[name] = {"exit": int(rc), "seconds": int(seconds)}
# the training's SIGINT at its time limit is expected (exit 124 of timeout, or 130): it saved what it had
train = status.get("antmaze", {})
train["ok"] = train.get("exit") == 0 or (train.get("exit") in (124, 130) and "timesteps_reached" in timings)
for name in ("tests", "update_speed"):
    if name in status:
        status[name]["ok"] = status[name]["exit"] == 0
summary = {"commit": commit, "dirty": dirty == "true", "device": device, "gpu": gpu or None, "steps": status}
if (out / "update_speed.json").is_file():
    summary["update_speed"] = json.loads((out / "update_speed.json").read_text())["rows"]
summary["antmaze"] = {key: value for key, value in timings.items() if key != "evaluations"}
(out / "summary.json").write_text(json.dumps(summary, indent=2))
print(json.dumps(summary, indent=2))
sys.exit(0 if all(step.get("ok") for step in status.values()) else 1)
EOF
RESULT=$?
rm -rf "$TRAIN_DIR" "$STATUS_FILE"
exit $RESULT
