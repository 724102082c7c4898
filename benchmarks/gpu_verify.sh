#!/bin/bash
# The CUDA checks of issues 11-13, in one command of about 8 minutes on an H100 (plus about 2 minutes of
# kernel compilation on a fresh machine; the first steps have the timeouts for it):
# CUDA tests of the step graph, fused multigrid, foam in solids, re-run, resume and readback; the
# paper-scale targets (frames, MG, P2G; the Newton peer apart); the writer's layer parts and the
# writer figure with and without checkpoints; per-kernel breakdowns; the re-run timing; the MG sweep.
# OUT=folder for the results. STEPS=the steps to run, in this order (default: all of them):
#   tests paper layer loop loop_nockpt kernels_tb kernels_dam newton rerun mg
# and, only when named: suite_paper (the whole paper suite, the Newton peer included, with plots),
# suite_full (the full suite without the Newton peer, with plots). LEFT=seconds the whole may take:
# a step that would start with less than 20 s left is skipped, and the suites get what is left.
OUT="${OUT:-results/gpu_verify}"; mkdir -p "$OUT"; export PYTHONUNBUFFERED=1
STEPS=" ${STEPS:-tests paper layer loop loop_nockpt kernels_tb kernels_dam newton rerun mg} "
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader; df -h /dev/shm | tail -1
T0=$(date +%s); L="$OUT"/log.txt
el() { echo "$1 rc=$2 $(( $(date +%s)-T0 ))s" | tee -a $L; }
left() { echo $(( ${LEFT:-100000} - ($(date +%s)-T0) )); }
has() { [[ "$STEPS" == *" $1 "* ]] && { [ $(left) -ge 20 ] || { echo "$1 skipped: $(left)s left" | tee -a $L; false; }; }; }
if has tests; then
timeout ${TEST_TIMEOUT:-300} python3 -m pytest -q -rf -k "cuda and not cpu" tests/test_step_graph.py tests/test_foam_solids.py tests/test_foam_rerun.py tests/test_multigrid_fused.py tests/test_loop.py tests/test_pressure.py tests/test_temporal_denoiser.py tests/test_readback.py tests/test_writer.py tests/test_benchmarks.py > "$OUT"/tests.txt 2>&1; el tests $?
tail -15 "$OUT"/tests.txt
fi
has paper && { timeout 240 python3 -m benchmarks.run --device cuda --suite paper --cases 'frame_two*,frame_dam*,pressure_mg*,p2g*' --no-plots --out "$OUT"/cuda_paper.json >> $L 2>&1; el paper $?; }
has layer && { timeout 60 python3 -m benchmarks.writer_layer --out "$OUT"/writer_layer.json >> $L 2>&1; el layer $?; }
has loop && { timeout 150 python3 -m benchmarks.loop_cases outputs --device cuda --scene two_boxes --frames 40 --out "$OUT"/cuda_loop.json >> $L 2>&1; el loop $?; }
has loop_nockpt && { timeout 90 python3 -m benchmarks.loop_cases outputs --device cuda --scene two_boxes --frames 40 --set output.checkpoint_every=0 --out "$OUT"/cuda_loop_nockpt.json >> $L 2>&1; el loop_nockpt $?; }
has kernels_tb && { timeout 60 python3 -m benchmarks.kernel_breakdown --scene two_boxes --out "$OUT"/kernels_two_boxes.json > /dev/null 2>> $L; el kernels_tb $?; }
has kernels_dam && { timeout 60 python3 -m benchmarks.kernel_breakdown --scene dam_break --set domain.resolution=128 --set time.cfl=5.0 --warmup 15 --out "$OUT"/kernels_dam128.json > /dev/null 2>> $L; el kernels_dam $?; }
has newton && { timeout 150 python3 -m benchmarks.run --device cuda --suite paper --cases 'frame_newton*' --no-plots --out "$OUT"/cuda_newton.json >> $L 2>&1; el newton $?; }
if has rerun; then
rm -rf /tmp/tb /tmp/tb2
timeout 25 python3 -m foam_warp.run scenes/two_boxes.yaml --device cuda --frames 12 --out /tmp/tb > /dev/null 2>> $L; el full $?
timeout 20 python3 -m foam_warp.run scenes/two_boxes.yaml --device cuda --frames 12 --water-from /tmp/tb --out /tmp/tb2 > /dev/null 2>> $L; el rerun $?
python3 - >> $L 2>&1 <<'PY'
import json, statistics
for k in ("/tmp/tb", "/tmp/tb2"):
    recs = [json.loads(l) for l in open(k + "/frames.jsonl") if l.strip()]
    w = [r["wall_ms"] for r in recs[3:]]
    print(k, "frames", len(recs), "median wall_ms/frame", statistics.median(w), "foam last", recs[-1].get("foam", {}).get("foam_count"))
PY
fi
has mg && { timeout 25 python3 -m benchmarks.mg_sweep --device cuda --res 150 --configs default --repeat 5 --out "$OUT"/mg_default.json >> $L 2>&1; el mg $?; }
has suite_paper && { timeout $(( $(left) < 300 ? $(left) : 300 )) python3 -m benchmarks.run --device cuda --suite paper --out "$OUT"/suite_paper.json >> $L 2>&1; el suite_paper $?; }
has suite_full && { timeout $(( $(left) < 240 ? $(left) : 240 )) python3 -m benchmarks.run --device cuda --suite full --cases 'p2g*,g2p*,pressure*,splat*,step*,usd*,curvature*,denoise*,filter*,foam*,frame_two*,frame_dam*' --out "$OUT"/suite_full.json >> $L 2>&1; el suite_full $?; }
grep -v "^\s*$" $L | grep -v "it/s\]\|frame/s\]" | tail -80
