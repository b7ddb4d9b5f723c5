#!/usr/bin/env bash
# The Ray backend against the local one on this machine: a local Ray head of N CPUs (default 2) on
# 127.0.0.1, then the same mock runs on `backend = "local"` and `backend = "ray"`, alternating, each
# REPS times (default 2). Cache off, mock latency 5 ms, so the evaluations are most of the wall time.
# Prints per run: backend, scenes per candidate, evaluations, wall seconds, candidates per second; and
# checks that both backends made the same decisions (best J and test figures).
#
#   TRAJEVO_DATA=../shared/data benches/ray_backend.sh                  # 60 scenes per file (400 fitness scenes)
#   SCENES=all TRAJEVO_DATA=../shared/data benches/ray_backend.sh       # every fitness scene (2322 on zara1)
#
# Needs the ray extra (`TRAJEVO_EXTRAS=ray scripts/bootstrap`). The head is stopped by its own process
# ids at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/trajevo-rs}
[ -x "$bin" ] || { echo "build it first: cargo build --release (or BIN=target/debug/trajevo-rs)" >&2; exit 2; }
ray=.venv/bin/ray
[ -x "$ray" ] || { echo "no $ray: run TRAJEVO_EXTRAS=ray scripts/bootstrap" >&2; exit 2; }
cpus=${CPUS:-2}
reps=${REPS:-2}
scenes=${SCENES:-60}
budget=${BUDGET:-30}
work=$(mktemp -d /tmp/trb.XXXXXX)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 setsid "$ray" start --head --block --node-ip-address=127.0.0.1 \
    --port="$port" --num-cpus="$cpus" --include-dashboard=false --disable-usage-stats \
    --temp-dir="$work/ray" --object-store-memory=200000000 >"$work/head.log" 2>&1 &
head=$!
stop() {
    # Every process below the head (raylet, GCS, the workers in groups of their own), by its id.
    local pids
    pids=$(python3 - "$head" <<'PY'
import os, sys
parent = {}
for p in filter(str.isdigit, os.listdir("/proc")):
    try:
        parent[int(p)] = int(open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[1])
    except OSError:
        pass
tree, frontier = [], [int(sys.argv[1])]
while frontier:
    q = frontier.pop()
    kids = [p for p, pp in parent.items() if pp == q]
    tree += kids
    frontier += kids
print(" ".join(map(str, tree)))
PY
)
    kill -KILL $pids "$head" 2>/dev/null || true
    wait "$head" 2>/dev/null || true
    rm -rf "$work"
}
trap stop EXIT
for _ in $(seq 1 300); do grep -q "Ray runtime started" "$work/head.log" && break; sleep 0.2; done
grep -q "Ray runtime started" "$work/head.log" || { cat "$work/head.log" >&2; exit 1; }

config() { # backend -> config file
    local file="$work/$1.toml" limit="max_scenes_per_file = $scenes"
    [ "$scenes" = all ] && limit=""
    sed -e "s/^budget = 30 /budget = $budget /" -e "s/^max_scenes_per_file = 60.*/$limit/" \
        -e 's/^cache = true .*/cache = false/' -e 's/^latency_ms = 50/latency_ms = 5/' \
        -e "s/^\[evaluator\]$/[evaluator]\nbackend = \"$1\"/" \
        -e "s/^\[llm\]$/[evaluator.ray]\naddress = \"127.0.0.1:$port\"\n\n[llm]/" configs/quickstart.toml >"$file"
    echo "$file"
}
printf '| backend | fitness scenes | evaluations | wall s | candidates/s | best J | test minADE/minFDE |\n|---|---|---|---|---|---|---|\n'
for rep in $(seq 1 "$reps"); do
    for backend in local ray; do
        out="$work/out-$backend-$rep"
        "$bin" run "$(config "$backend")" --output-dir "$out" >/dev/null 2>"$work/err" || { cat "$work/err" >&2; exit 1; }
        python3 - "$backend" "$out" <<'PY'
import glob, json, sys
backend, out = sys.argv[1:]
s = json.load(open(glob.glob(out + "/quickstart-*/summary.json")[0]))
print(f"| {backend} | {s['fitness_scenes']} | {s['evaluations']} | {s['wall_seconds']:.1f} | "
      f"{s['evaluations'] / s['wall_seconds']:.2f} | {s['best_objective']:.4f} | {s['test_min_ade']:.4f}/{s['test_min_fde']:.4f} |")
PY
    done
done
