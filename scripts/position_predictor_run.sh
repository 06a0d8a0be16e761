#!/usr/bin/env bash
# Collect frames for the 3D position predictor and train it (paper App. B.4), for one task.
#
#   scripts/position_predictor_run.sh obstacle-push            # or pick-and-place
#   FRAMES=50000 SHARDS=12 EPOCHS=4 THREADS=4 OUT=runs/pp scripts/position_predictor_run.sh pick-and-place
#
# The paper used 50,000 frames and 40,000 updates of batch 4 (= 160,000 samples, ~4 epochs of
# 40,000 training frames). Collection runs SHARDS processes in parallel (one core each, seeds
# SEED0+i); a shard already on disk is kept, so a rerun resumes. Training then reads every shard
# and writes $OUT/<task>/model/{model.safetensors,predictor.json,metrics.json}; use that folder
# as `silo train --embedding position-predictor --embedding-weights DIR`.
# Sizing (2-core dev box, shared, nice 19): ~15 frames/s per collecting process (render alone
# ~40 frames/s), training ~12-20 s per epoch per 1,000 frames on one thread.
set -euo pipefail

TASK=${1:-obstacle-push}
FRAMES=${FRAMES:-50000}
SHARDS=${SHARDS:-8}
EPOCHS=${EPOCHS:-4}
THREADS=${THREADS:-0}
SEED0=${SEED0:-1000}
OUT=${OUT:-runs/position-predictor}/$TASK
PY=${PY:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl}

mkdir -p "$OUT/frames"
per=$(((FRAMES + SHARDS - 1) / SHARDS))
pids=()
for i in $(seq 0 $((SHARDS - 1))); do
    shard="$OUT/frames/shard-$i.npz"
    if [[ -f $shard ]]; then continue; fi
    "$PY" -m silo embeddings collect --task "$TASK" --frames "$per" --seed $((SEED0 + i)) --out "$shard" \
        >"$OUT/frames/shard-$i.log" 2>&1 &
    pids+=($!)
done
for pid in "${pids[@]}"; do
    wait "$pid" || { echo "a collection shard failed; see $OUT/frames/*.log" >&2; exit 1; }
done
echo "collected $((per * SHARDS)) frames in $OUT/frames"

"$PY" -m silo embeddings train --data "$OUT"/frames/shard-*.npz --epochs "$EPOCHS" --threads "$THREADS" \
    --out "$OUT/model" | tee "$OUT/train.log"
