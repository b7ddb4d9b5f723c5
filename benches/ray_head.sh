# Sourced by the Ray benchmarks: checks BIN and the venv's ray, makes $work, starts a local Ray head
# of $cpus CPUs on 127.0.0.1 (its GCS port in $port) and stops it on exit, by the ids of every process
# below it (raylet, GCS, the workers in groups of their own); then removes $work.
bin=${BIN:-target/release/trajevo-rs}
[ -x "$bin" ] || { echo "build it first: cargo build --release (or BIN=target/debug/trajevo-rs)" >&2; exit 2; }
ray=.venv/bin/ray
[ -x "$ray" ] || { echo "no $ray: run TRAJEVO_EXTRAS=ray scripts/bootstrap" >&2; exit 2; }
cpus=${CPUS:-2}
work=$(mktemp -d /tmp/trb.XXXXXX)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 setsid "$ray" start --head --block --node-ip-address=127.0.0.1 \
    --port="$port" --num-cpus="$cpus" --include-dashboard=false --disable-usage-stats \
    --temp-dir="$work/ray" --object-store-memory=200000000 >"$work/head.log" 2>&1 &
head=$!
stop() {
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
