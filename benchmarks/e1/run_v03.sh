#!/usr/bin/env bash
# E1 v03 (issue 39 item 5): hopper-medium, hopper-medium-replay, walker2d-medium-replay and
# maze2d-umaze, MTM, DT, d3rlpy's IQL and Doctor, 20,000 steps, 3 seeds, evaluated every
# 2,500 steps (8 checkpoints x 10 episodes), on data built in the portable mode. Doctor's
# cells joined the plan when the double-check issue (38) landed (the script runs the cells
# seed by seed, task by task, in the order of --methods; sessions ran the baselines' cells
# first, with the same options and fewer --tasks / --methods: commands.json). Every cell
# resumes (a finished one is skipped, a stopped one continues from its last checkpoint), so
# the script is run again each session; the cells' JSONs are copied into the results folder
# as they finish (every minute while it runs: commit them), and the results folder's cells
# are copied back into OUT before it starts, so on a wiped machine the committed cells
# count as done.
#
#   bash benchmarks/e1/run_v03.sh [OUT]          # OUT defaults to /work/runs/e1-v03
#   bash benchmarks/e1/run_v03.sh --dry-run      # what is done and what is left (and plan.json)
#
# Needs the four datasets (`doctor-rl data build TASK`, ~50 min each for the locomotion
# ones on one core) and d3rlpy's venv (`doctor-rl baselines setup-d3rlpy`).
set -euo pipefail
dry=()
if [[ ${1:-} == --dry-run ]]; then dry=(--dry-run); shift; fi
out=${1:-/work/runs/e1-v03}
results=docs/results/e1_benchmark/v03_cpu20k
export OMP_NUM_THREADS=1
mkdir -p "$out/cells" "$results/cells"
cp -n "$results"/cells/*.json "$out/cells/" 2>/dev/null || true
if [[ ${#dry[@]} -eq 0 ]]; then
  # copy each finished cell out as it comes (a cell's JSON is written by rename, whole)
  ( while kill -0 $$ 2>/dev/null; do
      cp -n "$out"/cells/*.json "$results/cells/" 2>/dev/null || true; sleep 60
    done ) &
fi
sweep=(--tasks hopper-medium,hopper-medium-replay,walker2d-medium-replay,maze2d-umaze
  --methods mtm,dt,iql,doctor --seeds 3 --preset cpu --steps 20000 --eval-every 2500 --episodes 10
  --threads 1 --out "$out" --quiet)
# The whole sweep's cells, for the report's list of what is missing (plan.json).
doctor-rl benchmark "${sweep[@]}" --dry-run --write-plan
cp "$out"/plan.json "$results/"
if [[ ${#dry[@]} -gt 0 ]]; then exit 0; fi
doctor-rl benchmark "${sweep[@]}"
cp -n "$out"/cells/*.json "$results/cells/"
cp "$out"/commands.json "$results/" 2>/dev/null || true
doctor-rl report "$results"
