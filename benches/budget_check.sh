#!/usr/bin/env bash
# Every recorded heuristic (../shared/recorded/*/candidates/*.py and best.py) and every published one
# (benches/heuristics/trajevo_published_*.py) scored by `trajevo-rs eval` on every split's test part
# under the DEFAULT time budget (no --timeout-s, no --time-ms-per-scene), and one heuristic that loops
# forever, which must time out. Prints one row per evaluation: pass / timeout / failed (kind),
# ms/scene (the candidate's CPU time per scene: every CPU second of its process, its import included,
# which is what the budget limits), its CPU and wall seconds, the evaluation's seconds, the limit it
# ran under; then the counts.
#
#   TRAJEVO_DATA=../shared/data benches/budget_check.sh            # everything (long: ~500 evaluations)
#   TRAJEVO_DATA=../shared/data benches/budget_check.sh FILE...    # these heuristics only
#
# Exit status: 0 when every heuristic passed everywhere and the looping one timed out, else 1.
set -u
cd "$(dirname "$0")/.."
bin=${BIN:-target/release/trajevo-rs}
recorded=${RECORDED:-../shared/recorded}
[ -x "$bin" ] || { echo "build it first: cargo build --release" >&2; exit 2; }
if [ $# -gt 0 ]; then
    heuristics=("$@")
else
    heuristics=(benches/heuristics/trajevo_published_*.py "$recorded"/*/best.py "$recorded"/*/candidates/*.py)
fi
splits=(eth hotel univ zara1 zara2 sdd)
looper=$(mktemp --suffix=.py)
trap 'rm -f "$looper"' EXIT
printf 'def predict_trajectory(t):\n    while True:\n        pass\n' > "$looper"

row() { # heuristic split -> one table row; sets $verdict
    local json
    json=$("$bin" eval --heuristic "$1" --split "$2" --part test --json 2>/dev/null)
    python3 - "$1" "$2" "$json" <<'PY'
import json, re, sys
name, split, text = sys.argv[1], sys.argv[2], sys.argv[3]
try:
    d = json.loads(text)
except ValueError:
    print(f"| {name} | {split} | error (no report) | | | |"); sys.exit(3)
f = d.get("failure") or {}
verdict = "pass" if d.get("status") == "ok" else ("timeout" if f.get("kind") == "timeout" else f"failed ({f.get('kind')})")
ms = d.get("ms_per_scene")
if ms is None:
    m = re.search(r"([0-9.]+) ms/scene of CPU;", f.get("message", ""))
    ms = float(m.group(1)) if m else None
limit = re.search(r"; ((?:limit|cap) [^)]*)\)", f.get("message", ""))
cpu, wall = d.get("cpu_seconds"), d.get("wall_seconds")
num = lambda v, p: "" if v is None else f"{v:.{p}f}"
print(f"| {name} | {split} | {verdict} | {num(ms, 2)} | {num(cpu, 1)} | {num(wall, 1)} | {d.get('seconds', 0):.1f} | {d.get('scenes')} | {limit.group(1) if limit else ''} |")
sys.exit({"pass": 0, "timeout": 1}.get(verdict, 2))
PY
}

echo "| heuristic | split | verdict | ms/scene (CPU) | CPU s | wall s | seconds | scenes | limit (when it failed) |"
echo "|---|---|---|---:|---:|---:|---:|---:|---|"
pass=0 timeouts=0 failed=0
for h in "${heuristics[@]}"; do
    for s in "${splits[@]}"; do
        row "$h" "$s"
        case $? in 0) pass=$((pass + 1)) ;; 1) timeouts=$((timeouts + 1)) ;; *) failed=$((failed + 1)) ;; esac
    done
done
row "$looper" eth
looped=$?
echo
echo "$pass passed, $timeouts timed out, $failed failed otherwise; the endless loop $( [ $looped -eq 1 ] && echo 'timed out (stopped)' || echo 'was NOT stopped by a timeout')"
[ $timeouts -eq 0 ] && [ $failed -eq 0 ] && [ $looped -eq 1 ]
