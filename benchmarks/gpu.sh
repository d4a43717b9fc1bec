#!/usr/bin/env bash
# The headline benchmarks on a GPU machine, in at most 10 minutes, as JSON (and Markdown).
#
#   bash benchmarks/gpu.sh            # from the repository root
#   OUT=/some/dir bash benchmarks/gpu.sh
#
# Uses .venv/bin/python if present (else $PYTHON or python3). If JAX sees no GPU it
# tries once `pip install -e .[dev] jax[cuda12]` (needs the network). Everything ends
# within BUDGET_S seconds (default 590): each benchmark runs under `timeout`, its own
# limit or what is left of the budget; one that fails, times out or finds no time left is
# recorded in $OUT/status.txt and the others still run. Writes to ${OUT:-benchmarks/results/gpu}: machine.json (nvidia-smi's
# card and JAX's devices), env.json, train.json, sweep.json, flops.json, BENCHMARKS.md
# (their sections) and the figures. Exits non-zero if any benchmark failed.
set -uo pipefail

DEADLINE=$((SECONDS + ${BUDGET_S:-590}))
OUT=${OUT:-benchmarks/results/gpu}
PY=${PYTHON:-$(test -x .venv/bin/python && echo .venv/bin/python || echo python3)}
mkdir -p "$OUT"
: > "$OUT/status.txt"

has_gpu() {
    "$PY" -c 'import jax, sys; sys.exit(jax.default_backend() != "gpu")' 2>/dev/null
}

if ! has_gpu; then
    echo "JAX sees no GPU: installing jax[cuda12]" >&2
    timeout 120 "$PY" -m pip install -q -e ".[dev]" "jax[cuda12]" || true
fi
if ! has_gpu; then
    echo "still no GPU visible to JAX; the numbers below would be CPU numbers" >&2
    echo "no-gpu" >> "$OUT/status.txt"
fi

# The card, as nvidia-smi names it, and what JAX sees.
GPU_NAMES=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || echo unavailable)
GPU_NAMES="$GPU_NAMES" "$PY" - "$OUT/machine.json" <<'EOF'
import json, os, sys
import jax
names = [line.strip() for line in os.environ["GPU_NAMES"].splitlines() if line.strip()]
json.dump({"nvidia_smi_name": names, "backend": jax.default_backend(),
           "devices": [str(d) for d in jax.devices()],
           "device_kind": jax.devices()[0].device_kind}, open(sys.argv[1], "w"), indent=2)
EOF

failed=0
left() {  # left LIMIT: LIMIT seconds, or fewer if less of the budget is left
    local remaining=$((DEADLINE - SECONDS))
    echo $(($1 < remaining ? $1 : remaining))
}

run() {  # run LIMIT NAME ARGS...: python -m benchmarks.NAME ARGS under its time limit
    local seconds name=$2
    seconds=$(left "$1")
    shift 2
    if [ "$seconds" -le 0 ]; then
        echo "$name skipped: no time left" | tee -a "$OUT/status.txt"
        failed=1
        return
    fi
    local start=$SECONDS
    timeout "$seconds" "$PY" -m "benchmarks.$name" "$@" --out "$OUT/$name.json" \
        --markdown "$OUT/BENCHMARKS.md"
    local code=$?
    echo "$name rc=$code $((SECONDS - start))s" | tee -a "$OUT/status.txt"
    [ "$code" -eq 0 ] || failed=1
}

# 510 s of limits in all, leaving time for the checks above and the figures.
run 150 env --num-envs 1024 4096 16384 65536 --num-uavs 5 30 --steps 100 --repeats 5 \
    --impls ours simple_tag
run 150 train --num-envs 4096 16384 --iterations 10 --repeats 3
run 120 sweep --sizes 1 4 --num-envs 4096 --iterations 10
run 90 flops --num-envs 4096 --iterations 5 --repeats 3 --matmul-square 8192
seconds=$(left 30)
if [ "$seconds" -gt 0 ]; then
    timeout "$seconds" "$PY" -m benchmarks.figures --results "$OUT" --out "$OUT/figures" \
        --markdown "$OUT/BENCHMARKS.md" || failed=1
else
    echo "figures skipped: no time left" | tee -a "$OUT/status.txt"
    failed=1
fi

echo "results in $OUT (status: $OUT/status.txt)"
exit "$failed"
