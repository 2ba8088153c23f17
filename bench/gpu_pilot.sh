#!/usr/bin/env bash
# The GPU pilot (issue 28 §5): one command that fits one short lease of a bare, offline GPU machine
# (one H100, torch 2.11 or later, no moderngl / trimesh / rtree / zlib-ng), run from the tree with
# PYTHONPATH=. and the data bench/pilot_prepare.py made on a CPU beforehand:
#
#   (a) bench/train_bench.py at the paper's scale (--config paper), all seven variants on CUDA:
#       steps/s and peak memory, measured (docs/training.md had only a FLOP estimate);
#   (b) a two-seed pilot of the paper's main translation finding, Perspective vs Perspective-Direct
#       with model.roi_geometry: false (the paper's network), trained on the prepared sequences,
#       predicted on the held-out test sequences and scored against the image-free references
#       (box-only, constant) by bench/pilot_score.py.
#
#   python3 bench/pilot_prepare.py                   # on a CPU: pilot_data/ (a few MB; never commit it)
#   bench/gpu_pilot.sh [DATA]                        # on the GPU machine (carry pilot_data/ with the run)
#   bench/gpu_pilot.sh --dry-run                     # the same steps on a CPU, tiny sizes, ~1-2 minutes
#
# Every step runs under bench/without_modules.py, which hides moderngl, trimesh, rtree and zlib-ng
# as the GPU machine lacks them, so the dry run proves the GPU run needs none of them.
# Results go to $OUT (default a new temporary folder): train_bench.json, runs/<variant>-s<seed>/,
# pilot.json, pilot.md, pilot_summary.json; one JSON line is printed at the end. Environment:
# PILOT_STEPS (steps per run, default 1500; dry run 4), SEEDS (default "0 1"), BENCH_S / RUN_S
# (time limits of step a and of each run, default 120 / 80 s; each prediction gets PREDICT_S, 20 s: the
# whole stays under 9 minutes, 120 + 4 x (80 + 20) + scoring; the dry run allows more).
set -euo pipefail
DRY=0
if [ "${1:-}" = "--dry-run" ]; then DRY=1; shift; fi
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/.." && pwd)
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
OUT=${OUT:-$(mktemp -d "${TMPDIR:-/tmp}/gpu_pilot.XXXXXX")}
mkdir -p "$OUT/runs"
SEEDS=${SEEDS:-"0 1"}
PY=(python3 "$HERE/without_modules.py" moderngl,trimesh,rtree,zlib_ng)
t0=$(date +%s)
if [ $DRY -eq 1 ]; then
  DATA=${1:-$OUT/data}
  [ -f "$DATA/prepare.json" ] || python3 "$HERE/pilot_prepare.py" --dry-run -o "$DATA" > "$OUT/prepare.log"
  DEVICE=cpu
  STEPS=${PILOT_STEPS:-4}
  BENCH=(--config paper --config cpu_small --device cpu --steps 1 --warmup 0 --threads 1)
  CONFIG=(--config paper --config cpu_small --config "$DATA/pilot.yaml")
  export OMP_NUM_THREADS=1
  RUN_S=${RUN_S:-240} PREDICT_S=${PREDICT_S:-120} BENCH_S=${BENCH_S:-300}  # a loaded CI machine, not a lease
else
  DATA=${1:-$ROOT/pilot_data}
  DEVICE=cuda
  STEPS=${PILOT_STEPS:-1500}
  BENCH=(--config paper --device cuda --steps 10 --warmup 2)
  CONFIG=(--config paper --config "$DATA/pilot.yaml")
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
fi
[ -f "$DATA/prepare.json" ] || { echo "no $DATA/prepare.json: run bench/pilot_prepare.py first" >&2; exit 2; }
python3 -c 'import torch; print("torch", torch.__version__, "cuda", torch.cuda.is_available())'

# (a) paper-scale throughput and peak memory of the seven variants
set +e
timeout --signal=TERM --kill-after=10 "${BENCH_S:-120}" "${PY[@]}" "$HERE/train_bench.py" "${BENCH[@]}" \
  > "$OUT/train_bench.json" 2> "$OUT/train_bench.log"
echo "train_bench: rc $?" >&2
set -e

# (b) Perspective vs Perspective-Direct (roi_geometry: false), two seeds, held-out sequences
for seed in $SEEDS; do
  printf 'seed: %s\ncache_dir: %s\n' "$seed" "$DATA/cache" > "$OUT/seed$seed.yaml"
  for v in perspective perspective_direct; do
    run="$OUT/runs/$v-s$seed"
    set +e
    timeout --signal=TERM --kill-after=10 "${RUN_S:-80}" "${PY[@]}" -m uwhandles train -q --variant "$v" \
      "${CONFIG[@]}" --config "$OUT/seed$seed.yaml" --iterations "$STEPS" --device "$DEVICE" \
      --train "$DATA/train.json" --val "$DATA/val.json" -o "$run" > "$run.log" 2>&1
    echo "train $v seed $seed: rc $?" >&2
    set -e
    ckpt="$run/best.pt"; [ -f "$ckpt" ] || ckpt="$run/last.pt"
    if [ -f "$ckpt" ]; then
      timeout --signal=TERM --kill-after=5 "${PREDICT_S:-20}" "${PY[@]}" -m uwhandles predict -q --checkpoint "$ckpt" "$DATA/test.json" --device "$DEVICE" \
        -o "$run/predictions.json" >> "$run.log" 2>&1 || echo "predict $v seed $seed failed" >&2
    fi
  done
done
"${PY[@]}" "$HERE/pilot_score.py" "$DATA" "$OUT" > "$OUT/pilot_score.json"
python3 - "$OUT" "$(( $(date +%s) - t0 ))" "$DRY" <<'PY'
import json, pathlib, sys
out, wall, dry = pathlib.Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
lines = [l for l in (out / "train_bench.json").read_text().splitlines() if l.strip().startswith("{")]
bench = json.loads(lines[-1]) if lines else None
score = json.loads((out / "pilot.json").read_text())
summary = {"bench": "gpu_pilot", "dry_run": dry, "out": str(out), "wall_s": wall,
           "train_bench": bench, "pilot": score["variants"], "references": {k: score["runs"][k] for k in ("Box-only", "Constant")}}
(out / "pilot_summary.json").write_text(json.dumps(summary, indent=1))
print(json.dumps(summary))
PY
