#!/bin/bash
# Issue 14, step 2 of 2 on the GPU machine (after training/gpu/data.sh): train the fast temporal
# network at three flicker weights and the DnCNN baseline at once on the one GPU, each until its
# validation loss is flat (2% over the last fifth of the steps, from MIN_STEPS on) or MINUTES pass
# (a later call resumes: RESUME=1 adds --resume); then evaluate all
# on the three held-out scenes (one process per scene) and time every preset. OUT=results folder.
# SMALL=1: a CPU smoke test of this script. PHASE=train or PHASE=eval: that half only (default both).
DATA="${DATA:-/tmp/d14}"; RUNS="${RUNS:-/tmp/r14}"; OUT="${OUT:-results/issue14}"; MINUTES="${MINUTES:-8}"
mkdir -p "$OUT" "$RUNS"; export PYTHONUNBUFFERED=1
# FROM=folder holding an earlier call's runs_best.tar and runs_last_<run>.tar files (on a fresh machine: carried in
# a git-ignored folder, after training/gpu/data.sh has made the data again): unpacked into RUNS, and the runs resume.
# (one runs_last_<run>.tar per run, so each stays under the 16 MB a returned file may have)
if [ -n "$FROM" ]; then for t in "$FROM"/runs_best.tar "$FROM"/runs_last*.tar; do
  [ -f "$t" ] || { echo "FROM=$FROM: no $(basename "$t")" >&2; exit 2; }; tar -xf "$t" -C "$RUNS"; done; RESUME=1; fi
T0=$(date +%s); L="$OUT"/log14.txt
el() { echo "$1 rc=$2 $(( $(date +%s)-T0 ))s" | tee -a "$L"; }
DIRS=$(ls -d "$DATA"/r* | grep -v log); DEV=cuda; EV=(--frames 30 --repeats 20 --set domain.resolution=80)
COMMON=(--batch 16 --lr-every ${LR_EVERY:-1500} --lr-gamma 0.8 --val-every 250 --val-patches 256 --steps 100000 --until-flat 0.02 --min-steps ${MIN_STEPS:-15000})
if [ -n "$SMALL" ]; then DEV=cpu; MINUTES=0.3; COMMON=(--batch 2 --patch 32 --lr-every 20 --lr-gamma 0.75 --val-every 10 --val-patches 4 --steps 60 --until-flat 0.02 --workers 0)
  EV=(--frames 3 --repeats 1 --set domain.resolution=16 --set "screen.resolution=[64,48]"); fi
# WEIGHTS: the flicker weights trained (run names w02, w05, w1 for 0.02, 0.05, 0.1); TRAIN_DNCNN=0: no DnCNN run,
# the evaluation's DnCNN is then DNCNN (default training/report/dncnn.pt, the long-trained baseline).
# VARIANTS="name=checkpoint ...": more networks in the evaluation (for example the shipped weights).
# INIT=checkpoint / DNCNN_INIT=checkpoint: the temporal runs / the DnCNN run start from these weights (fine-tuning;
# their preset must be PRESET's); a resume ignores them.
# LR, DNCNN_LR, LR_EVERY: the learning rates (temporal runs, DnCNN) and the steps per x0.8 decay.
# PRESET: the U-Net preset of the temporal runs (default fast; small is 2.8x its parameters at about its speed).
W=(${WEIGHTS:-0.02 0.05 0.1}); NAMES=(); for w in "${W[@]}"; do NAMES+=("w${w#0.}"); done
if [ "${TRAIN_DNCNN:-1}" = 1 ]; then DNCNN="${DNCNN:-$RUNS/dncnn/best.pt}"; DN=(dncnn); else DNCNN="${DNCNN:-training/report/dncnn.pt}"; DN=(); fi
if [ "${PHASE:-train}" = train ]; then
for i in "${!W[@]}"; do
  python3 -m training.train --data $DIRS --out "$RUNS/${NAMES[$i]}" --arch unet --preset ${PRESET:-fast} --temporal \
    --temporal-weight ${W[$i]} --lr ${LR:-1e-3} --time-limit $MINUTES --device $DEV "${COMMON[@]}" --no-progress ${RESUME:+--resume} ${INIT:+--init "$INIT"} > "$RUNS/${NAMES[$i]}.log" 2>&1 &
done
[ ${#DN[@]} -gt 0 ] && python3 -m training.train --data $DIRS --out "$RUNS/dncnn" --arch dncnn --preset paper --lr ${DNCNN_LR:-3e-4} \
  --time-limit $MINUTES --device $DEV "${COMMON[@]}" --no-progress ${RESUME:+--resume} ${DNCNN_INIT:+--init "$DNCNN_INIT"} > "$RUNS/dncnn.log" 2>&1 &
wait; el train 0
for r in "${NAMES[@]}" "${DN[@]}"; do echo "$r: $(cat $RUNS/$r/metrics.json 2>/dev/null | tr -d '\n ' | head -c 600)" | tee -a "$L"; tail -2 $RUNS/$r.log >> "$L"; done
LOGS=(); for r in "${NAMES[@]}" "${DN[@]}"; do LOGS+=("$r" "$r.log"); tar -cf "$OUT/runs_last_$r.tar" -C "$RUNS" "$r/last.pt"; done
tar -cf "$OUT"/runs_best.tar -C "$RUNS" --exclude=last.pt "${LOGS[@]}"
tar -czf "$OUT"/data_manifests.tar.gz -C "$DATA" $(cd "$DATA" && ls -d r*/manifest.json gen_*.log 2>/dev/null)
fi
[ "$PHASE" = train ] && exit 0
for s in training/heldout/*.yaml; do
  n=$(basename $s .yaml)
  VAR=(); for r in "${NAMES[@]:1}"; do VAR+=(--variant "$r=$RUNS/$r/best.pt"); done
  for v in $VARIANTS; do VAR+=(--variant "$v"); done
  timeout 150 python3 -m training.evaluate --scenes $s --checkpoint "$RUNS/${NAMES[0]}/best.pt" "${VAR[@]}" \
    --dncnn "$DNCNN" --device $DEV "${EV[@]}" --out "$RUNS/eval/$n" > "$RUNS/eval_$n.log" 2>&1 &
done
wait; el eval 0
tail -n 3 "$RUNS"/eval_*.log >> "$L"
tar -czf "$OUT"/eval.tar.gz -C "$RUNS" eval
timeout ${BENCH_TIMEOUT:-120} python3 -m benchmarks.denoise_cases --device $DEV --repeat ${BENCH_REPEAT:-50} > "$OUT"/denoise_bench.json 2>> "$L"; el bench $?
ls -la "$OUT"; grep -h "all criteria" -A0 "$RUNS"/eval/*/report.md | tee -a "$L"
