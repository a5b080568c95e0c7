#!/usr/bin/env bash
# Build dempar and run the full scaling table (all seven methods, 1-16 threads) at
# size large (64,000 spheres) into docs/results/<machine-slug>/paper-large/.
#
# Meant for a machine with 16 physical cores; on fewer, the rows above the core
# count are run but marked oversubscribed.  About 2-4 minutes on 16 cores
# (the bench's warm-up once, 20,000 steps at large so the bed is packed, then
# 7 x 5 x 3 timed segments of 200 steps, the schedule model for 1..64 threads,
# peak memory of every method; then bench/cell_order.py, the two cell orders
# side by side at the same thread counts, another warm-up and ~1 minute; then
# bench/lock_cost.py, the critical section's cost for the schedule model, ~1 minute).
#
#   bench/run_scaling.sh                 # build, run, write docs/results/<slug>/paper-large/
#   PEER=lammps bench/run_scaling.sh     # also LAMMPS at 1 and 2 threads (+3 min)
#   SKIP_BUILD=1 STEPS=100 bench/run_scaling.sh
#
# Environment (all optional): PYTHON, SIZE (large), STEPS (200), WARMUP (the bench's default),
# REPEATS (3), THREADS (1,2,4,8,16), PEER (empty or lammps), OUT (folder),
# SKIP_BUILD (1 = use the installed build), OMP_PROC_BIND (close), OMP_PLACES (cores).
set -euo pipefail

cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
SIZE=${SIZE:-large}
STEPS=${STEPS:-200}
REPEATS=${REPEATS:-3}
THREADS=${THREADS:-1,2,4,8,16}

# what a failed build or an odd table needs explained, before anything runs
echo "== $("$PY" -V 2>&1); $(gcc --version 2>/dev/null | head -1 || echo 'no gcc'); $(nproc) CPUs" >&2
"$PY" - <<'PY' >&2 || true
import importlib.metadata as m
print("== build tools:", ", ".join(f"{p} {m.version(p)}" if p in {d.metadata["Name"].lower() for d in m.distributions()} else f"{p} missing"
                                  for p in ("setuptools", "cython", "numpy", "matplotlib")))
PY

if [[ "${SKIP_BUILD:-0}" != 1 ]]; then
    echo "== building dempar (pip install -e .)" >&2
    # offline machines build with the installed setuptools (>= 77 needed);
    # otherwise pip fetches the build requirements
    "$PY" -m pip install -e . --no-build-isolation -q || "$PY" -m pip install -e . -q
fi
"$PY" -c 'import dempar, sys; sys.exit(0 if dempar.openmp_enabled() else
          "dempar was built without OpenMP: a scaling table would be meaningless")'

# One thread per core, threads kept where they start: the usual set-up of a
# scaling study.  Both are recorded in the JSON; override to compare.
export OMP_PROC_BIND=${OMP_PROC_BIND:-close}
export OMP_PLACES=${OMP_PLACES:-cores}
unset OMP_NUM_THREADS   # the bench sets threads per call

SLUG=$("$PY" -c 'from dempar.bench.machine import machine_slug; print(machine_slug())')
OUT=${OUT:-docs/results/$SLUG/paper-$SIZE}
CORES=$("$PY" -c 'import dempar.threads as t; print(t.physical_cores())')
MAXT=${THREADS##*,}
if (( CORES < MAXT )); then
    echo "== note: $CORES physical cores < $MAXT threads: those rows will be marked oversubscribed" >&2
fi

ARGS=(--size "$SIZE" --steps "$STEPS" --repeats "$REPEATS"
      --threads "$THREADS" --memory all --paper --out "$OUT")
if [[ -n "${WARMUP:-}" ]]; then
    ARGS+=(--warmup "$WARMUP")
fi
if [[ -n "${PEER:-}" ]]; then
    ARGS+=(--peer "$PEER")
fi

echo "== python -m dempar.bench ${ARGS[*]}  (OMP_PROC_BIND=$OMP_PROC_BIND OMP_PLACES=$OMP_PLACES)" >&2
mkdir -p "$OUT"
start=$(date +%s)
"$PY" -m dempar.bench "${ARGS[@]}" | tee "$OUT/stdout.md"
# the two cell orders side by side at every thread count: rows cut across the
# axis with the most cells (the default) against across z
CO=(--size "$SIZE" --threads "$THREADS" --chunks "$THREADS" --steps "$STEPS"
    --repeats "$REPEATS" --out "$OUT/cell-order")
if [[ -n "${WARMUP:-}" ]]; then
    CO+=(--warmup "$WARMUP")
fi
echo "== python bench/cell_order.py ${CO[*]}" >&2
"$PY" bench/cell_order.py "${CO[@]}" > /dev/null
# what a locked pair update costs on this machine: the schedule model above
# charges schedule.LOCK_COST, measured on the 2-core development guest
LC=(--size "$SIZE" --out "$OUT/lock-cost")
if [[ -n "${WARMUP:-}" ]]; then
    LC+=(--warmup "$WARMUP")
fi
echo "== python bench/lock_cost.py ${LC[*]}" >&2
"$PY" bench/lock_cost.py "${LC[@]}" > /dev/null
echo "== done in $(( $(date +%s) - start )) s; results in $OUT/" >&2
