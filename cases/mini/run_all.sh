#!/usr/bin/env bash
# Run every mini study's sweep into runs/mini_<study>/ and copy the small results
# (sweep.json, each member's summary.json, analysis.json and figures) to docs/mini_results/<study>/.
# Usage: cases/mini/run_all.sh [study ...]      (default: all, in the order below)
#        VARY="insertion.v_vf=0.5" cases/mini/run_all.sh 4_1_2_at_once_sparse   (only these values)
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
studies=${*:-"4_2_4_force_model_equivalence 4_2_2_velocity_fluctuation 4_1_1_at_once_dense 4_1_2_at_once_sparse 4_2_1_stream_vs_at_once 4_2_3_domain_size"}
for s in $studies; do
  start=$(date +%s)
  if [ -n "${VARY:-}" ]; then
    "$BIN/jaxdem" sweep "cases/mini/$s.toml" --out "runs/mini_$s" --vary "$VARY"
  else
    "$BIN/jaxdem" sweep "cases/mini/$s.toml" --out "runs/mini_$s"
  fi
  mkdir -p "docs/mini_results/$s"
  cp "runs/mini_$s/sweep.json" "runs/mini_$s/sweep.png" "docs/mini_results/$s/"
  for d in runs/mini_$s/*/; do
    m=$(basename "$d")
    mkdir -p "docs/mini_results/$s/$m"
    cp "$d/summary.json" "$d/analysis.json" "$d/profile.png" "$d/coordination.png" "$d/snapshot.png" \
       "docs/mini_results/$s/$m/"
  done
  echo "$s ${VARY:-(its [sweep])}: $(( $(date +%s) - start )) s wall" | tee -a docs/mini_results/wall_times.txt
done
