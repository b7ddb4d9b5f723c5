#!/usr/bin/env bash
# The control table of docs/results.md: the offline (LLM-free) search against the mock LLM, three seeds each, with
# ZARA1 and ETH held out, budget 50, 100 scenes per fitness file. Prints a markdown table of means and
# standard deviations over the seeds. usage: benches/offline_vs_mock.sh [OUTPUT_DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
scripts/bootstrap
cargo build --release --quiet --bin trajevo-rs
out=${1:-runs/offline-vs-mock}
mkdir -p "$out"
for split in zara1 eth; do
  for provider in offline mock; do
    for seed in 0 1 2; do
      cfg="$out/$split-$provider-s$seed.toml"
      cat > "$cfg" <<TOML
[run]
name = "$split-$provider-s$seed"
split = "$split"
budget = 50
seed = $seed
[data]
max_scenes_per_file = 100
[evaluator]
cache = false
[llm]
provider = "$provider"
[llm.mock]
seed = $seed
latency_ms = 5
TOML
      target/release/trajevo-rs run "$cfg" --output-dir "$out" > /dev/null
    done
  done
done
python3 - "$out" <<'PY'
import glob, json, statistics, sys
out = sys.argv[1]
rows = {}
for path in glob.glob(f"{out}/*/summary.json"):
    s = json.load(open(path))
    name = path.split("/")[-2]
    split, provider = name.split("-")[0], name.split("-")[1]
    rows.setdefault((split, provider), []).append(s)
def ms(values):
    return f"{statistics.mean(values):.4f} ± {statistics.stdev(values):.4f}" if len(values) > 1 else f"{values[0]:.4f}"
print("| held out | search | runs | seed J | best J (fitness) | test minADE | test minFDE |")
print("|---|---|---|---|---|---|---|")
for (split, provider), ss in sorted(rows.items()):
    print(f"| {split} | {provider} | {len(ss)} | {ms([s['seed_objective'] for s in ss])} | {ms([s['best_objective'] for s in ss])} | "
          f"{ms([s['test_min_ade'] for s in ss])} | {ms([s['test_min_fde'] for s in ss])} |")
PY
