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
splits=${SPLITS:-zara1,eth}
seeds=${SEEDS:-0}
scenes=${SCENES:-20}
budget=${BUDGET:-12}
. benches/ray_head.sh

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
