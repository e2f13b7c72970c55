#!/usr/bin/env bash
# The device check, for when a GPU is lent (run it once, within the lease):
#   bash benchmarks/gpu_check.sh            (on the device: `run` with command "bash benchmarks/gpu_check.sh")
# Prints and writes to $OUT (default benchmarks/gpu_out): the JAX version and devices, then
# bench_cubes.py (spheres and the paper's cubes, particle-steps/s, compile excluded) at SIZES, then
# bench_precision.py (double against mixed precision, interleaved; PRECISION_CASES), then step_kernels.py (the kernels a running chunk executes, from a jax.profiler trace, and the fusions of the
# compiled HLO; on a GPU the trace also holds host-side events: compare its names with the HLO's before
# quoting the executed count), then bench_cubes.py at UNROLLED_SIZE (4000) with the midway solve's first stage
# as a loop (the CPU's form; the GPU's default writes it out: compare the two runs' cube / sphere ratios).
# Then PAPER_STEPS (1000) steps of cases/paper/4_2_4_force_model_equivalence.toml at full width (180 um x
# 180 um, capacity 360 000 cubes; `jaxdem run`, its summary.json: steps, particle-steps/s, compile seconds).
# At most 200 + 120 + 2 x 80 + 100 s of timeouts (under 10 minutes with the start).
# Plain python only (the device has JAX, h5py, scipy, matplotlib; nothing is installed there).
# Tested on the CPU with: SIZES="300" STEPS=4 REPEATS=1 KERNEL_SPHERES=200 KERNEL_CUBES=100 PAPER_STEPS=20 \
#   PAPER_COUNT=3000 PRECISION_CASES="spheres:500 cubes:100" UNROLLED_SIZE=300 bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/gpu_out}
SIZES=${SIZES:-"4000 32000 128000"}
STEPS=${STEPS:-40}
REPEATS=${REPEATS:-2}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
PY=${PYTHON:-python3}
"$PY" -c "import jax, platform; print('python', platform.python_version(), 'jax', jax.__version__); print(jax.devices())" \
  | tee "$OUT/devices.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null | tee -a "$OUT/devices.txt" || true
# shellcheck disable=SC2086
timeout "${BENCH_TIMEOUT:-200}" "$PY" benchmarks/bench_cubes.py --sizes $SIZES --steps "$STEPS" --repeats "$REPEATS" \
  | tee "$OUT/bench_cubes.txt"
timeout "${PRECISION_TIMEOUT:-120}" "$PY" benchmarks/bench_precision.py --cases ${PRECISION_CASES:-spheres:32000 cubes:4000} \
  --steps "$STEPS" --turns "${PRECISION_TURNS:-3}" | tee "$OUT/bench_precision.txt" || echo "bench_precision.py did not finish"
timeout "${KERNELS_TIMEOUT:-80}" "$PY" benchmarks/step_kernels.py --spheres "${KERNEL_SPHERES:-4000}" \
  --cubes "${KERNEL_CUBES:-4000}" | tee "$OUT/step_kernels.txt" || echo "step_kernels.py did not finish"
# the cubes' midway solve with its first stage as the CPU's loop (the GPU writes it out by default): which is faster here
timeout "${KERNELS_TIMEOUT:-80}" "$PY" benchmarks/bench_cubes.py --sizes "${UNROLLED_SIZE:-4000}" --steps "$STEPS" \
  --repeats "$REPEATS" --unrolled off | tee "$OUT/bench_cubes_loop.txt" || echo "bench_cubes.py --unrolled off did not finish"
CASE=cases/paper/4_2_4_force_model_equivalence.toml
DURATION=$("$PY" -c "from jaxdem.host.config import load_case; print(${PAPER_STEPS:-1000} * load_case('$CASE').resolved.dt)")
rm -rf "$OUT/paper_4_2_4"
timeout "${PAPER_TIMEOUT:-100}" "$PY" -m jaxdem.host.cli run "$CASE" --out "$OUT/paper_4_2_4" --no-progress \
  --set run.duration="$DURATION" --set run.chunk_steps=$(( ${PAPER_STEPS:-1000} / 2 )) --set run.snapshots=0 \
  ${PAPER_COUNT:+--set particles.count=$PAPER_COUNT} | tail -5 | tee "$OUT/paper_4_2_4.txt" \
  || echo "the paper case did not finish"
