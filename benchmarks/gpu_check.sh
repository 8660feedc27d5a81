#!/usr/bin/env bash
# The GPU path in one command (issue 25): the physics validation tests with every Simulator on
# numerics.arch=cuda (benchmarks/pytest_arch.py), then the scaling bench (benchmarks/scaling.py)
# on cuda, all into one log. Tests that fail do not stop the bench; the exit status is 1 if anything failed.
#
#   benchmarks/gpu_check.sh [--dry-run] [LOG]      (LOG default: gpu_check-<UTC time>.log here)
#
# --dry-run (or DRY_RUN=1): the same commands on arch=cpu, the bench at tiny sizes, to check this
# script on a machine without a GPU. PYTHON (default .venv/bin/python) picks the interpreter.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
DRY=${DRY_RUN:-0}
if [ "${1:-}" = "--dry-run" ]; then DRY=1; shift; fi
LOG=${1:-gpu_check-$(date -u +%Y%m%d-%H%M%S).log}
TESTS=(tests/test_impacts.py tests/test_conservation.py tests/test_walls.py tests/test_neighbours.py tests/test_determinism.py)
if [ "$DRY" = 1 ]; then
    ARCH=cpu
    BENCH=(--particles 3000 4000 --threads 1 --steps 50 --repeats 2 --settle-s 0.02)
else
    ARCH=cuda
    BENCH=(--particles 6000 16000 35000 130000 500000 --threads 1 --steps 400 --repeats 3 --settle-s 0.4)
fi
failed=0
run() {  # one step: its command line and its output into the log
    echo "== $(date -u +%H:%M:%S) $*" | tee -a "$LOG"
    "$@" 2>&1 | tee -a "$LOG"
    local rc=${PIPESTATUS[0]}
    echo "== rc $rc" | tee -a "$LOG"
    [ "$rc" = 0 ] || failed=1
}
echo "gpu_check: arch $ARCH$([ "$DRY" = 1 ] && echo ' (dry run)'), $(git rev-parse --short HEAD 2>/dev/null), $(date -u)" | tee "$LOG"
[ "$ARCH" = cuda ] && run nvidia-smi
run "$PY" -c "import taichi as ti; ti.init(arch=ti.$ARCH); a = ti.lang.impl.current_cfg().arch; print('taichi', ti.__version__, 'on', a.name)
raise SystemExit(0 if '$ARCH' == 'cpu' or a == ti.$ARCH else 'taichi fell back to ' + a.name)"
run env MIXERLAB_TEST_ARCH="$ARCH" PYTHONPATH=benchmarks "$PY" -m pytest -p pytest_arch "${TESTS[@]}"
run "$PY" benchmarks/scaling.py --arch "$ARCH" "${BENCH[@]}" --json "${LOG%.log}.json"
echo "gpu_check: $([ "$failed" = 0 ] && echo 'all passed' || echo 'SOMETHING FAILED'); log $LOG" | tee -a "$LOG"
exit "$failed"
