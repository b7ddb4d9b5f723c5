#!/usr/bin/env bash
# The time a candidate is judged and ranked by does not depend on the machine's load: each heuristic
# scored by `trajevo-rs eval` on a test part alone, then beside busy loops (HOGS of them, default two
# per core), printing its CPU ms/scene (what the budget limits and the speed objective ranks), its
# process's wall ms/scene, and the loaded/alone ratio of each, in the same command.
#
#   TRAJEVO_DATA=../shared/data benches/cpu_vs_load.sh                    # CVM, the published heuristic
#   TRAJEVO_DATA=../shared/data HOGS=6 SPLIT=univ benches/cpu_vs_load.sh FILE...
set -u
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/trajevo-rs}
[ -x "$bin" ] || { echo "build it first: cargo build --release (or BIN=target/debug/trajevo-rs)" >&2; exit 2; }
split=${SPLIT:-zara1}
hogs=${HOGS:-$((2 * $(nproc)))}
if [ $# -gt 0 ]; then heuristics=("$@"); else heuristics=(python/baselines/cvm.py benches/heuristics/trajevo_published_eth.py); fi

measure() { # heuristic -> "cpu_ms wall_ms verdict"
    "$bin" eval --heuristic "$1" --split "$split" --json 2>/dev/null | python3 -c '
import json, sys
d = json.load(sys.stdin)
n = d["scenes"]
cpu, wall = d["cpu_seconds"] * 1000 / n, d["wall_seconds"] * 1000 / n
print(f"{cpu:.3f} {wall:.3f} " + d["status"])'
}

pids=()
stop() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; pids=(); }
trap stop EXIT
echo "split $split test, $hogs busy loops beside the loaded runs, $(nproc) cores; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "| heuristic | CPU ms/scene alone | loaded | ratio | wall ms/scene alone | loaded | ratio | verdicts |"
echo "|---|---:|---:|---:|---:|---:|---:|---|"
for h in "${heuristics[@]}"; do
    read -r cpu_a wall_a ok_a <<<"$(measure "$h")"
    for _ in $(seq "$hogs"); do sh -c 'while :; do :; done' & pids+=($!); done
    read -r cpu_l wall_l ok_l <<<"$(measure "$h")"
    stop
    python3 -c "
a, b, c, d = map(float, '$cpu_a $cpu_l $wall_a $wall_l'.split())
print(f'| $h | {a:.3f} | {b:.3f} | {b / a:.2f} | {c:.3f} | {d:.3f} | {d / c:.2f} | $ok_a / $ok_l |')"
done
