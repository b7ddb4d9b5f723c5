#!/usr/bin/env bash
# Independent kill-and-resume trials against an uninterrupted run (the figure in docs/reliability.md, "Crash safety"):
# the quickstart with the built-in mock is run once uninterrupted, then TRIALS times killed with SIGKILL
# at a pseudo-random moment (0.3 to 4.5 s in) and resumed to the end; each trial's summary.json must
# equal the uninterrupted one but for the folder, the times and the number of invocations.
# usage: benches/kill_resume.sh [TRIALS] [OUTPUT_DIR]   (TRAJEVO_BIN: the binary, default the debug build)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
trials=${1:-20}
out=${2:-runs/kill-resume}
bin=${TRAJEVO_BIN:-target/debug/trajevo-rs}
[ -x "$bin" ] || cargo build --quiet --bin trajevo-rs
rm -rf "$out" && mkdir -p "$out"
sed 's/latency_ms = 50/latency_ms = 5/; s/cache = true/cache = false/' configs/quickstart.toml > "$out/run.toml"
folder() { find "$1" -mindepth 1 -maxdepth 1 -type d -name 'quickstart-*' 2> /dev/null | head -n 1 || true; }
comparable() {
  python3 -c 'import json,sys; s=json.load(open(sys.argv[1])); [s.pop(k, None) for k in ("run_dir","wall_seconds","invocations","journal")]; print(json.dumps(s, sort_keys=True))' "$1/summary.json"
}
"$bin" run "$out/run.toml" --output-dir "$out/reference" > /dev/null 2>&1
expected=$(comparable "$(folder "$out/reference")")
same=0
state=12345
for t in $(seq 1 "$trials"); do
  state=$(( (state * 1103515245 + 12345) % 2147483648 ))
  wait_ms=$(( 300 + state % 4200 ))
  "$bin" run "$out/run.toml" --output-dir "$out/t$t" > /dev/null 2>&1 &
  pid=$!
  sleep "$(printf '%d.%03d' $((wait_ms / 1000)) $((wait_ms % 1000)))"
  kill -KILL "$pid" 2> /dev/null || true
  wait "$pid" 2> /dev/null || true
  dir=$(folder "$out/t$t")
  before=0
  if [ -z "$dir" ]; then
    echo "trial $t: killed at $wait_ms ms, before the run folder existed: run again"
    "$bin" run "$out/run.toml" --output-dir "$out/t$t" > /dev/null 2>&1
    dir=$(folder "$out/t$t")
  else
    before=$(grep -c '"event":"llm"' "$dir/events.jsonl" || true)
    if grep -q '"event":"run_finished"' "$dir/events.jsonl"; then
      echo "trial $t: the run had finished when killed at $wait_ms ms: not a trial"; exit 1
    fi
    "$bin" resume "$dir" > /dev/null 2>&1
  fi
  got=$(comparable "$dir")
  if [ "$got" = "$expected" ]; then
    same=$((same + 1)); echo "trial $t: killed at $wait_ms ms with ${before:-0} of 60 LLM answers journaled: same summary"
  else
    echo "trial $t: killed at $wait_ms ms: DIFFERENT summary"; diff <(echo "$expected" | tr ',' '\n') <(echo "$got" | tr ',' '\n') || true
  fi
done
echo "$same of $trials kill-and-resume trials ended with the uninterrupted run's summary"
[ "$same" -eq "$trials" ]
