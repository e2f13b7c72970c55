#!/usr/bin/env bash
# The device check, ready for a session that is lent a GPU (run it once, within the lease):
#   bash benchmarks/gpu_check.sh            (on the device: `run` with command "bash benchmarks/gpu_check.sh")
# Prints and writes to $OUT (default benchmarks/gpu_out): the JAX version and devices, then
# bench_cubes.py (spheres and the paper's cubes, particle-steps/s, compile excluded) at SIZES, then
# step_kernels.py (the kernels a running chunk executes, from a jax.profiler trace, and the fusions of the
# compiled HLO; on a GPU the trace also holds host-side events: compare its names with the HLO's before
# quoting the executed count), with the cube geometry's default stragglers = "solve" and with "next_step".
# At most 250 + 2 x 100 s of timeouts (under 8 minutes with the start).
# Plain python only (the device has JAX, h5py, scipy, matplotlib; nothing is installed there).
# Tested on the CPU with: SIZES="300" STEPS=4 REPEATS=1 KERNEL_SPHERES=200 KERNEL_CUBES=100 bash benchmarks/gpu_check.sh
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
timeout "${BENCH_TIMEOUT:-250}" "$PY" benchmarks/bench_cubes.py --sizes $SIZES --steps "$STEPS" --repeats "$REPEATS" \
  | tee "$OUT/bench_cubes.txt"
timeout "${KERNELS_TIMEOUT:-100}" "$PY" benchmarks/step_kernels.py --spheres "${KERNEL_SPHERES:-4000}" \
  --cubes "${KERNEL_CUBES:-4000}" | tee "$OUT/step_kernels.txt" || echo "step_kernels.py did not finish"
timeout "${KERNELS_TIMEOUT:-100}" "$PY" benchmarks/step_kernels.py --spheres "${KERNEL_SPHERES:-4000}" \
  --cubes "${KERNEL_CUBES:-4000}" --stragglers next_step | tee "$OUT/step_kernels_next_step.txt" \
  || echo "step_kernels.py --stragglers next_step did not finish"
