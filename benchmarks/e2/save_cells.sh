#!/usr/bin/env bash
# Copy the result files of every finished E2 run (its train summary and its evaluation
# JSONs, a few kB each, and each finished seed's alignment.json) from ROOT into docs/results/e2_alignment/v04/cells/sSEED/METHOD_VARIANT/,
# so each finished cell is committed as it comes (the run folders, with weights, are not).
# Runs shared by several variants (random, max: links to the alignment run) are copied once,
# with the alignment run: their evaluation files are in its eval/ folder.
#   bash benchmarks/e2/save_cells.sh [ROOT]
set -euo pipefail
root=${1:-/work/runs/e2-v04}
out=docs/results/e2_alignment/v04/cells
declare -A name=([align]=alignment [order]=order [dtcheck]=dtcheck)
for variant in align order dtcheck; do
  for run in "$root"/$variant/s*/runs/*; do
    [[ -d $run && ! -L $run && -f $run/train_summary.json ]] || continue
    seed=$(basename "$(dirname "$(dirname "$run")")")
    method=$(basename "$run" | sed 's/-top0-s[0-9]*$//')
    dest=$out/$seed/${method}_${name[$variant]}
    mkdir -p "$dest"
    cp "$run"/train_summary.json "$dest"/
    if compgen -G "$run/eval/*.json" > /dev/null; then cp "$run"/eval/*.json "$dest"/; fi
    echo "$dest: $(ls "$dest" | wc -l) files"
  done
done
# Each finished (variant, seed) summary: what `run_v04.sh merge` reads.
for summary in "$root"/*/s*/alignment.json; do
  [[ -f $summary ]] || continue
  seed=$(basename "$(dirname "$summary")")
  variant=$(basename "$(dirname "$(dirname "$summary")")")
  mkdir -p "$out/$seed"
  cp "$summary" "$out/$seed/${variant}_alignment.json"
  echo "$out/$seed/${variant}_alignment.json"
done
