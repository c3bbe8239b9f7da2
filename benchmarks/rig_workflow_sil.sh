#!/usr/bin/env bash
# The rig workflow through the SIL rig, as the README runs it (rig check, collect, fit, tune, track,
# all with --plant), for the seeds given (default 0 1 2); prints one JSON line per seed with the step
# times and the circle_4s figures. About 10 minutes a seed. Run it from the clone, with ssmpc installed:
#   bash benchmarks/rig_workflow_sil.sh [OUT_DIR] [SEED ...]
set -euo pipefail
out=${1:-runs/rig_workflow}
shift || true
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
here=$(cd "$(dirname "$0")/.." && pwd)
for s in "${seeds[@]}"; do
  d="$out/sil$s"; mkdir -p "$d"
  sed "s/^seed = 0$/seed = $s/" "$here/examples/sil_rig.toml" > "$d/sil.toml"
  grep -q "^seed = $s$" "$d/sil.toml"
  P=(--plant ssmpc.hardware.sil:SILRig --config "$d/sil.toml")
  t0=$(date +%s)
  ssmpc rig check "${P[@]}" --json > "$d/check.json"
  t1=$(date +%s)
  ssmpc collect "${P[@]}" --out "$d" --seed "$s" --no-progress > "$d/collect.log" 2>&1
  t2=$(date +%s)
  ssmpc fit ssm --decays "$d"/decays/*.h5 --forced "$d"/forced/*.h5 --out "$d/ssm.npz" > "$d/fit.log" 2>&1
  t3=$(date +%s)
  ssmpc tune "${P[@]}" --model "$d/ssm.npz" --data "$d" --seed "$s" --out "$d/settings.json" --no-progress \
      > "$d/tune.log" 2>&1
  t4=$(date +%s)
  ssmpc track "${P[@]}" --model "$d/ssm.npz" --settings "$d/settings.json" --data "$d" --reference circle_4s \
      --seed "$s" --out "$d/track.h5" --json > "$d/track.json"
  t5=$(date +%s)
  python3 - "$d/track.json" "$s" $((t1 - t0)) $((t2 - t1)) $((t3 - t2)) $((t4 - t3)) $((t5 - t4)) <<'PY'
import json, sys
track = json.load(open(sys.argv[1]))
keys = ("mean_error_mm", "measured_mean_error_mm", "p95_error_mm", "overruns", "skipped_frames", "safety_stop_reason")
steps = dict(zip(("check_s", "collect_s", "fit_s", "tune_s", "track_s"), map(int, sys.argv[3:])))
print(json.dumps({"seed": int(sys.argv[2]), "reference": "circle_4s", **{k: track[k] for k in keys}, **steps}))
PY
done
