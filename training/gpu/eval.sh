#!/bin/bash
# The held-out evaluation of one network checkpoint against the filters and a DnCNN, one process per
# held-out scene (training/heldout/), 30 frames at grid resolution 80: OUT/eval.tar.gz.
# Needs: CKPT=network checkpoint, DNCNN=DnCNN checkpoint (default training/report/dncnn.pt), one GPU, and
# EVAL_TIMEOUT seconds per scene (default 120; the scenes run at once). DEV=device (default cuda:0), OUT=results folder.
CKPT="${CKPT:?}"; DNCNN="${DNCNN:-training/report/dncnn.pt}"; DEV="${DEV:-cuda:0}"; OUT="${OUT:-results/eval}"
E="${E:-/tmp/eval14}"; mkdir -p "$OUT" "$E"; export PYTHONUNBUFFERED=1; T0=$(date +%s)
for s in training/heldout/*.yaml; do
  n=$(basename $s .yaml)
  timeout ${EVAL_TIMEOUT:-120} python3 -m training.evaluate --scenes $s --checkpoint "$CKPT" --dncnn "$DNCNN" --device $DEV \
    --frames ${FRAMES:-30} --repeats 20 --set domain.resolution=${RES:-80} "$@" --out "$E/$n" > "$E/$n.log" 2>&1 &
done
wait; echo "eval $(( $(date +%s)-T0 ))s"; tail -n 2 "$E"/*.log
tar -czf "$OUT"/eval.tar.gz -C "$E" .
grep -h "all criteria" "$E"/*/report.md
