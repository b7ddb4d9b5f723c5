#!/usr/bin/env bash
# One candidate's latency on real (recorded) heuristics: `trajevo-rs eval` with 1 worker and with 2
# (one candidate's scenes split across both), against the published evaluation design re-created with
# a pool of 2 processes (benches/python/published.py). Interleaved, best of $REPEATS per side; the
# three must agree on the scores. Ratios, not times, are the result: the machine is shared.
#
# usage: benches/latency.sh [SPLIT] [HEURISTIC.py ...]   (default: zara1 and three recorded heuristics)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
data=${TRAJEVO_DATA:-$root/../shared/data}
recorded=${TRAJEVO_RECORDED:-$root/../shared/recorded}
repeats=${REPEATS:-3}
split=${1:-zara1}
shift || true
if [ $# -eq 0 ]; then
  set -- "$recorded/zara1-capable-model/best.py" "$recorded/zara1-capable-model/candidates/g0-init7.py" \
    "$recorded/eth-capable-model/best.py"
fi
for h in "$@"; do [ -f "$h" ] || { echo "latency: no heuristic at $h (set TRAJEVO_RECORDED)" >&2; exit 1; }; done
scripts/bootstrap
# BIN: a release binary built beforehand (e.g. copied aside while the checkout changes).
if [ -z "${BIN:-}" ]; then
  cargo build --release --quiet --bin trajevo-rs
fi
bin=${BIN:-target/release/trajevo-rs}
py=.venv/bin/python
export TRAJEVO_DATA=$data

# Prints "seconds min_ade" for one command's JSON line.
timed() {
  local start end out
  start=$(date +%s.%N)
  out=$("$@")
  end=$(date +%s.%N)
  "$py" -c 'import json,sys; o=json.loads(sys.argv[3].strip().splitlines()[-1]); s=o.get("summary", o); print(float(sys.argv[2])-float(sys.argv[1]), s["min_ade"])' "$start" "$end" "$out"
}

printf '| heuristic (%s test) | 1 worker | 2 workers | 2 / 1 | published, 2 processes | published / ours (2) |\n|---|---|---|---|---|---|\n' "$split"
for h in "$@"; do
  one=() two=() pub=() ades=()
  for _ in $(seq "$repeats"); do
    read -r t a < <(timed "$bin" eval --heuristic "$h" --split "$split" --workers 1 --timeout-s 1200 --json); one+=("$t"); ades+=("$a")
    read -r t a < <(timed "$bin" eval --heuristic "$h" --split "$split" --workers 2 --timeout-s 1200 --json); two+=("$t"); ades+=("$a")
    read -r t a < <(timed "$py" benches/python/published.py "$h" "$data" "$split" test 2); pub+=("$t"); ades+=("$a")
  done
  "$py" - "$h" "${one[*]}" "${two[*]}" "${pub[*]}" "${ades[*]}" <<'PY'
import os, sys
name, one, two, pub, ades = sys.argv[1], *[[float(x) for x in a.split()] for a in sys.argv[2:]]
assert max(ades) - min(ades) < 1e-5, f"{name}: the evaluations disagree: {ades}"
o, t, p = min(one), min(two), min(pub)
label = "/".join(name.split("/")[-3:])
print(f"| {label} | {o:.2f} s | {t:.2f} s | {t / o:.2f} | {p:.2f} s | {p / t:.2f}× |")
PY
done
