#!/usr/bin/env bash
# `sweep --backend ray` against the local sweep on this machine: a local Ray head of N CPUs (default 2)
# on 127.0.0.1, then the same mock sweep (SPLITS x SEEDS, default zara1,eth x 0; budget 12, 20 scenes
# per file) locally and with every point a Ray task, once each. Prints each sweep's wall seconds and
# checks that both wrote the same tables.
#
#   TRAJEVO_DATA=../shared/data BIN=target/debug/trajevo-rs benches/ray_sweep.sh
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
splits=${SPLITS:-zara1,eth}
seeds=${SEEDS:-0}
scenes=${SCENES:-20}
budget=${BUDGET:-12}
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

cfg="$work/sweep.toml"
sed -e "s/^budget = 30 /budget = $budget /" -e "s/^max_scenes_per_file = 60.*/max_scenes_per_file = $scenes/" \
    -e "s/^\[llm\]$/[evaluator.ray]\naddress = \"127.0.0.1:$port\"\n\n[llm]/" configs/quickstart.toml >"$cfg"
printf '| sweep | points | wall s |\n|---|---|---|\n'
for backend in local ray; do
    start=$(date +%s.%N)
    "$bin" sweep "$cfg" --splits "$splits" --seeds "$seeds" --backend "$backend" --output-dir "$work/sweep-$backend" \
        >/dev/null 2>"$work/err-$backend" || { cat "$work/err-$backend" >&2; exit 1; }
    end=$(date +%s.%N)
    points=$(find "$work/sweep-$backend" -mindepth 1 -maxdepth 1 -type d | wc -l)
    printf '| %s | %s | %.1f |\n' "$backend" "$points" "$(awk "BEGIN{print $end - $start}")"
done
cmp -s "$work/sweep-local/tables.md" "$work/sweep-ray/tables.md" || { echo "the tables differ" >&2; exit 1; }
echo "same tables: yes"
