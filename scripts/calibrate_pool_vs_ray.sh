#!/bin/bash
# The cost of calibrating a cell with a process pool and on a local Ray instance, alternating:
#   scripts/calibrate_pool_vs_ray.sh [CELL_YAML] [OUT_DIR]
# runs the same reduced `dual-arm-calibrate` (all stages, a few thousand labels) with `--workers 2`,
# on `ray start --head --num-cpus 2` and on `--num-cpus 4`, and prints each run's wall time and its
# stages' seconds (from OUT_DIR/<runner>/stamps). Needs the built workspace (`make setup`).
CELL=${1:-src/dual_arm_sim/config/cell_panda.yaml}
OUT=${2:-runs/calibrate_pool_vs_ray}
cd "$(dirname "$0")/.." && source scripts/env.sh
ARGS=(--cell-config "$CELL" --train-motions 4000 --test-motions 1000 --epochs 3 --hidden 128,128
      --table-sizes 10 --table-instances 6 --table-methods greedy matching)
run() {
  local tag=$1; shift
  rm -rf "$OUT/$tag"; mkdir -p "$OUT"
  local t0; t0=$(date +%s.%N)
  dual-arm-calibrate "${ARGS[@]}" --out "$OUT/$tag" "$@" > "$OUT/$tag.log" 2>&1
  local rc=$?
  local stages
  stages=$(python3 -c "import json, pathlib, sys; print(' '.join(f'{p.stem}={json.loads(p.read_text())[\"seconds\"]}' for p in sorted(pathlib.Path(sys.argv[1]).glob('*.json'))))" "$OUT/$tag/stamps")
  echo "$tag rc=$rc wall_s=$(python3 -c "import time; print(round(time.time() - $t0, 1))") $stages"
}
ray_head() { ray stop --force > /dev/null 2>&1; ray start --head --num-cpus "$1" --include-dashboard false > "$OUT/ray$1.log" 2>&1; }
run pool --workers 2
ray_head 2 && run ray2 --ray-address auto
ray_head 4 && run ray4 --ray-address auto
ray stop --force > /dev/null 2>&1
