#!/bin/bash
# Training the denoiser on one GPU, step 1 of 2: the training data. Every shipped scene x 2 seeds (seed 0
# with the scene's camera, seed 1 with a jittered one) x grid resolutions 48, 64 and 96, 30 frames
# each: 36 runs, 12 processes at once (4 shards per resolution, at most 170 s each; the whole takes
# about half a minute on an H100). Then the uncompressed cache the trainers share.
# Needs: the repository with its dependencies, one CUDA GPU, and room for the shards and their
# cache (a few GB) under DATA. DATA=folder (default /tmp/d14), SMALL=1 for a CPU smoke test of this script.
DATA="${DATA:-/tmp/d14}"; mkdir -p "$DATA"; export PYTHONUNBUFFERED=1
RES="48 64 96"; FRAMES=30; SHARDS=4; DEV="--device cuda:0"; EXTRA=()
if [ -n "$SMALL" ]; then RES="12 16"; FRAMES=4; SHARDS=2; DEV="--device cpu"; EXTRA=(--set "screen.resolution=[64,48]"); fi
T0=$(date +%s)
for R in $RES; do for I in $(seq 0 $((SHARDS-1))); do
  timeout 170 python3 -m training.generate --scenes scenes/*.yaml --seeds 2 --frames $FRAMES --shard $I/$SHARDS $DEV \
    --set domain.resolution=$R "${EXTRA[@]}" --out "$DATA/r$R" > "$DATA/gen_r${R}_$I.log" 2>&1 &
done; done
wait
echo "data: $(ls "$DATA"/r*/shard-*.npz | wc -l) shards in $(( $(date +%s)-T0 ))s"
grep -h "frames in" "$DATA"/gen_*.log | sort | tail -40
python3 - "$DATA" <<'PY'
import sys, time
from pathlib import Path
from training.dataset import MapStore, write_manifest
t0 = time.time()
dirs = sorted(str(p) for p in Path(sys.argv[1]).glob("r*") if p.is_dir())
for d in dirs:
    write_manifest(d)
s = MapStore(dirs)
print(f"cache: {len(s.frames)} frames of {len(s.shards)} shards in {time.time() - t0:.0f}s")
PY
