#!/usr/bin/env bash
# The Ray backend against the local one on this machine: a local Ray head of N CPUs (default 2) on
# 127.0.0.1, then the same mock runs on `backend = "local"`, on `backend = "ray"` with warm workers
# (actors, the default: "ray") and with a task per evaluation (`warm_workers = false`: "ray-cold"),
# in turn, each REPS times (default 2). Cache off, mock latency 5 ms, so the evaluations are most of the wall time.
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
reps=${REPS:-2}
scenes=${SCENES:-60}
budget=${BUDGET:-30}
. benches/ray_head.sh

config() { # local | ray | ray-cold -> config file
    local file="$work/$1.toml" limit="max_scenes_per_file = $scenes" backend=${1%-cold} warm=true
    [ "$scenes" = all ] && limit=""
    [ "$1" = ray-cold ] && warm=false
    sed -e "s/^budget = 30 /budget = $budget /" -e "s/^max_scenes_per_file = 60.*/$limit/" \
        -e 's/^cache = true .*/cache = false/' -e 's/^latency_ms = 50/latency_ms = 5/' \
        -e "s/^\[evaluator\]$/[evaluator]\nbackend = \"$backend\"/" \
        -e "s/^\[llm\]$/[evaluator.ray]\naddress = \"127.0.0.1:$port\"\nwarm_workers = $warm\n\n[llm]/" \
        configs/quickstart.toml >"$file"
    echo "$file"
}
printf '| backend | fitness scenes | evaluations | wall s | candidates/s | best J | test minADE/minFDE |\n|---|---|---|---|---|---|---|\n'
for rep in $(seq 1 "$reps"); do
    for backend in local ray ray-cold; do
        out="$work/out-$backend-$rep"
        "$bin" run "$(config "$backend")" --output-dir "$out" >/dev/null 2>"$work/err" || { cat "$work/err" >&2; exit 1; }
        python3 - "$backend" "$out" <<'PY'
import glob, json, sys
backend, out = sys.argv[1:]
s = json.load(open(glob.glob(out + "/quickstart-*/summary.json")[0]))
print(f"| {backend} | {s['fitness_scenes']} | {s['evaluations']} | {s['wall_seconds']:.1f} | "
      f"{s['evaluations'] / s['wall_seconds']:.2f} | {s['best_objective']:.4f} | {s['test_min_ade']:.4f}/{s['test_min_fde']:.4f} |")
print(repr((s["best_objective"], s["test_min_ade"], s["test_min_fde"], s["evaluations"])), file=open(out + "/../figures", "a"))
PY
    done
done
# Every run, on either backend, must have found the same best with the same test figures, to the bit.
[ "$(sort -u "$work/figures" | wc -l)" = 1 ] || { echo "the backends decided differently:" >&2; cat "$work/figures" >&2; exit 1; }
echo "same decisions on every backend: yes"
