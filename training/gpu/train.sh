#!/bin/bash
# Training the denoiser on one GPU, step 2 of 2 (after training/gpu/data.sh): train temporal networks
# (default: the fast preset at three flicker weights) and the DnCNN baseline at once on the one GPU, each until its
# validation loss is flat (2% over the last fifth of the steps, from MIN_STEPS on) or MINUTES pass
# (RESUME=1 continues every run from RUNS/<run>/last.pt: weights, Adam's state, schedule, history); then evaluate all
# on the three held-out scenes (one process per scene) and time every preset.
# Needs: the data of training/gpu/data.sh in DATA, the starting checkpoints named by INIT, DNCNN_INIT or NETS (if
# any), and MINUTES of training plus a few minutes of evaluation. OUT=results folder.
# SMALL=1: a CPU smoke test of this script. PHASE=train or PHASE=eval: that half only (default both).
DATA="${DATA:-/tmp/d14}"; RUNS="${RUNS:-/tmp/r14}"; OUT="${OUT:-results/issue14}"; MINUTES="${MINUTES:-8}"
mkdir -p "$OUT" "$RUNS"; export PYTHONUNBUFFERED=1
# FROM=folder holding the runs_best_<run>.tar and runs_last_<run>.tar files an earlier run of this script wrote to
# its OUT: unpacked into RUNS, and the runs resume (where RUNS is empty, after training/gpu/data.sh has made the
# data again). Each run's best.pt is packed in float16 with its curves and log; its last.pt only when under 15 MB,
# which Adam's state of a compact-sized network is not: such a run resumes only from RUNS itself (RESUME=1).
if [ -n "$FROM" ]; then for t in "$FROM"/runs_best_*.tar "$FROM"/runs_last_*.tar; do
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
# their preset must be PRESET's, or a smaller U-Net preset made from them, see foam_warp/denoise/narrow.py); a resume ignores them.
# LR, DNCNN_LR, LR_EVERY: the learning rates (temporal runs, DnCNN) and the steps per x0.8 decay. EVAL_TIMEOUT: seconds per scene;
# BENCH_ARGS: more arguments of the closing benchmark BENCH (default benchmarks.denoise_cases; for example
# --compile default --profile; BENCH=benchmarks.denoise_widths times the presets' widths).
# PRESET: the U-Net preset of the temporal runs (default fast; small is 2.8x its parameters at about its speed).
# NETS="name:preset:weight[:init[:lr[:arch]]] ...": the temporal runs one by one instead (default: one per WEIGHTS entry,
# named w02, w05, w1, of PRESET, starting from INIT); lr: that run's learning rate (default LR). A fine-tune of trained
# weights wants a lower one: from the shipped compact at 1e-3 the validation loss went from 0.38 to 9.4 in 10 steps.
# Example: NETS="half:compact_half:0.02 ct:compact:0.02:foam_warp/denoise/weights/default.pt:1e-4".
# arch: unet (default) or dncnn, e.g. a temporal DnCNN from the baseline's weights:
# NETS="dt:paper:0.05:training/report/temporal/cuda_2026-12-22/dncnn_ft.pt:1e-4:dncnn".
if [ -z "$NETS" ]; then for w in ${WEIGHTS:-0.02 0.05 0.1}; do NETS+="w${w#0.}:${PRESET:-fast}:$w:$INIT "; done; fi
NAMES=(); for n in $NETS; do NAMES+=("${n%%:*}"); done
if [ "${TRAIN_DNCNN:-1}" = 1 ]; then DNCNN="${DNCNN:-$RUNS/dncnn/best.pt}"; DN=(dncnn); else DNCNN="${DNCNN:-training/report/dncnn.pt}"; DN=(); fi
if [ "${PHASE:-train}" = train ]; then
for n in $NETS; do IFS=: read -r name preset w init lr arch <<< "$n"
  python3 -m training.train --data $DIRS --out "$RUNS/$name" --arch ${arch:-unet} --preset $preset --temporal \
    --temporal-weight $w --lr ${lr:-${LR:-1e-3}} --time-limit $MINUTES --device $DEV "${COMMON[@]}" --no-progress ${RESUME:+--resume} ${init:+--init "$init"} > "$RUNS/$name.log" 2>&1 &
done
[ ${#DN[@]} -gt 0 ] && python3 -m training.train --data $DIRS --out "$RUNS/dncnn" --arch dncnn --preset paper --lr ${DNCNN_LR:-3e-4} \
  --time-limit $MINUTES --device $DEV "${COMMON[@]}" --no-progress ${RESUME:+--resume} ${DNCNN_INIT:+--init "$DNCNN_INIT"} > "$RUNS/dncnn.log" 2>&1 &
wait; el train 0
for r in "${NAMES[@]}" "${DN[@]}"; do echo "$r: $(cat $RUNS/$r/metrics.json 2>/dev/null | tr -d '\n ' | head -c 600)" | tee -a "$L"; tail -2 $RUNS/$r.log >> "$L"; done
P="$RUNS/pack"; for r in "${NAMES[@]}" "${DN[@]}"; do
  rm -rf "$P/$r"; mkdir -p "$P/$r"; cp "$RUNS/$r.log" "$P/"; (cd "$RUNS/$r" && cp history.json metrics.json loss.png "$P/$r/" 2>/dev/null)
  python3 -m training.export "$RUNS/$r" --out "$P/$r/best.pt" >> "$L" 2>&1; rm -f "$P/$r/MODEL_CARD.md"
  tar -cf "$OUT/runs_best_$r.tar" -C "$P" "$r" "$r.log"
  if [ "$(stat -c %s "$RUNS/$r/last.pt" 2>/dev/null || echo 0)" -lt 15000000 ]; then tar -cf "$OUT/runs_last_$r.tar" -C "$RUNS" "$r/last.pt"
  else echo "$r/last.pt: $(( $(stat -c %s "$RUNS/$r/last.pt" 2>/dev/null || echo 0) / 1000000 )) MB, kept in $RUNS only (RESUME=1 on this warm machine resumes it)" | tee -a "$L"; fi
done
tar -czf "$OUT"/data_manifests.tar.gz -C "$DATA" $(cd "$DATA" && ls -d r*/manifest.json gen_*.log 2>/dev/null)
fi
[ "$PHASE" = train ] && exit 0
for s in training/heldout/*.yaml; do
  n=$(basename $s .yaml)
  VAR=(); for r in "${NAMES[@]:1}"; do VAR+=(--variant "$r=$RUNS/$r/best.pt"); done
  for v in $VARIANTS; do VAR+=(--variant "$v"); done
  timeout ${EVAL_TIMEOUT:-150} python3 -m training.evaluate --scenes $s --checkpoint "$RUNS/${NAMES[0]}/best.pt" "${VAR[@]}" \
    --dncnn "$DNCNN" --device $DEV "${EV[@]}" --out "$RUNS/eval/$n" > "$RUNS/eval_$n.log" 2>&1 &
done
wait; el eval 0
tail -n 3 "$RUNS"/eval_*.log >> "$L"
tar -czf "$OUT"/eval.tar.gz -C "$RUNS" eval
timeout ${BENCH_TIMEOUT:-120} python3 -m ${BENCH:-benchmarks.denoise_cases} --device $DEV --repeat ${BENCH_REPEAT:-50} $BENCH_ARGS > "$OUT"/denoise_bench.json 2>> "$L"; el bench $?
ls -la "$OUT"; grep -h "all criteria" -A0 "$RUNS"/eval/*/report.md | tee -a "$L"
