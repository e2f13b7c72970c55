#!/usr/bin/env bash
# Run every mini study's sweep into runs/mini_<study>/ and copy the small results
# (sweep.json, each member's summary.json, analysis.json and figures) to docs/mini_results/<study>/.
# Usage: cases/mini/run_all.sh [study ...]      (default: all, in the order below)
#        VARY="insertion.v_vf=0.5" cases/mini/run_all.sh 4_1_2_at_once_sparse   (only these values)
#        SEEDS=3 cases/mini/run_all.sh ...      (every member over 3 insertion seeds: sweep_stats.json; copied to
#                                               docs/mini_results/<study>_seeds/, so the single-seed results the
#                                               notebooks read stay as they are)
#        DEST=docs/mini_results/x cases/mini/run_all.sh <study>   (copy the results there instead)
# A study whose runs/mini_<study>/ already holds a sweep is continued (--resume): run it again after an interruption.
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
studies=${*:-"4_2_4_force_model_equivalence 4_2_2_velocity_fluctuation 4_1_1_at_once_dense 4_1_2_at_once_sparse 4_2_1_stream_vs_at_once 4_2_3_domain_size"}
for s in $studies; do
  start=$(date +%s)
  args=(--out "runs/mini_$s" --set "sweep.seeds=${SEEDS:-1}")
  [ -n "${VARY:-}" ] && args+=(--vary "$VARY")
  { [ -f "runs/mini_$s/sweep.json" ] || [ -f "runs/mini_$s/sweep_plan.json" ]; } && args+=(--resume)
  "$BIN/jaxdem" sweep "cases/mini/$s.toml" "${args[@]}"
  if [ "${SEEDS:-1}" -gt 1 ]; then dest=${DEST:-docs/mini_results/${s}_seeds}; else dest=${DEST:-docs/mini_results/$s}; fi
  mkdir -p "$dest"
  cp "runs/mini_$s/sweep.json" "runs/mini_$s/sweep_stats.json" "runs/mini_$s/sweep.png" "$dest/"
  [ -f "runs/mini_$s/sweep_profiles.png" ] && cp "runs/mini_$s/sweep_profiles.png" "$dest/"
  members=$("$BIN/python" -c 'import json, sys; print("\n".join(r["member"] for r in json.load(open(sys.argv[1]))))' \
            "runs/mini_$s/sweep.json")  # this sweep's members only, not older runs beside them
  for m in $members; do
    d="runs/mini_$s/$m"
    mkdir -p "$dest/$m"
    cp "$d/summary.json" "$d/analysis.json" "$d/profile.png" "$d/coordination.png" "$d/snapshot.png" "$dest/$m/"
  done
  echo "$s ${VARY:-(its [sweep])} seeds=${SEEDS:-1}: $(( $(date +%s) - start )) s wall" | tee -a docs/mini_results/wall_times.txt
done
