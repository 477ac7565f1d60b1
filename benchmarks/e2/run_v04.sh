#!/usr/bin/env bash
# E2 at 0.4 (issue 38 item 5): hopper-medium-replay, 20,000 steps, seeds 0-2, RADT's grid.
# Doctor (alignment), its random-choice control and max mode on the same trained runs,
# MTM and DT; and the two levers of item 6: the ordering term (6b) and DT with the double
# check (6a, alignment and its random-choice control). Every command resumes: finished
# trainings are reused and every (target, mode) evaluation is cached in its run folder,
# so the script can be stopped and started again (one session's share at a time).
#
#   bash benchmarks/e2/run_v04.sh SEED [ROOT [VARIANTS]]  # one seed's cells, in order
#   bash benchmarks/e2/run_v04.sh merge [ROOT]             # when seeds 0-2 are done
#
# ROOT defaults to /work/runs/e2-v04; the merged results go to docs/results/e2_alignment/v04/.
# VARIANTS (comma-separated, default all): align random max order dtcheck dtcheck_random.
# random / max evaluate align's Doctor run and dtcheck_random evaluates dtcheck's run, so
# they need that run trained first (in ROOT); e.g. the levers alone: "order,dtcheck,dtcheck_random".
set -euo pipefail
what=${1:?usage: run_v04.sh SEED|merge [ROOT [VARIANTS]]}
root=${2:-/work/runs/e2-v04}
variants=",${3:-align,random,max,order,dtcheck,dtcheck_random},"
for v in ${variants//,/ }; do
  case $v in align|random|max|order|dtcheck|dtcheck_random) ;;
    *) echo "run_v04.sh: unknown variant '$v' (allowed: align random max order dtcheck dtcheck_random)" >&2; exit 2;;
  esac
done
wanted() { [[ $variants == *",$1,"* ]]; }
# A variant that evaluates another variant's trained run refuses to start without it.
needs_run() {
  [[ -f $1/train_summary.json ]] && return 0
  echo "run_v04.sh: $2 evaluates $1, which is not trained; run its variant first" >&2; exit 2
}
common=(--task hopper-medium-replay --preset cpu --steps 20000 --threads 1 --grid literature
        --return-window-fraction 0.5 --num-candidates 64 --quiet)
out=docs/results/e2_alignment/v04
if [[ $what == merge ]]; then
  for variant in align random max order dtcheck dtcheck_random; do
    doctor-rl experiment alignment-merge "$root"/$variant/s{0,1,2}/alignment.json \
      --out "$out/$variant"
  done
  exit 0
fi
seed=$what
seeds=(--seeds 1 --first-seed "$seed")
export OMP_NUM_THREADS=1
if wanted align; then
  doctor-rl experiment alignment "${common[@]}" "${seeds[@]}" --methods doctor,mtm,dt \
    --out "$root/align/s$seed"
fi
for mode in random max; do  # the same trained Doctor run, another choice rule
  wanted $mode || continue
  needs_run "$root/align/s$seed/runs/doctor-top0-s$seed" $mode
  mkdir -p "$root/$mode/s$seed/runs"
  ln -sfn "$root/align/s$seed/runs/doctor-top0-s$seed" "$root/$mode/s$seed/runs/doctor-top0-s$seed"
  doctor-rl experiment alignment "${common[@]}" "${seeds[@]}" --methods doctor --mode "$mode" \
    --out "$root/$mode/s$seed"
done
if wanted order; then
  doctor-rl experiment alignment "${common[@]}" "${seeds[@]}" --methods doctor --order-weight 1 \
    --out "$root/order/s$seed"
fi
if wanted dtcheck; then
  doctor-rl experiment alignment "${common[@]}" "${seeds[@]}" --methods dt_check \
    --out "$root/dtcheck/s$seed"
fi
if wanted dtcheck_random; then
  needs_run "$root/dtcheck/s$seed/runs/dt_check-top0-s$seed" dtcheck_random
  mkdir -p "$root/dtcheck_random/s$seed/runs"
  ln -sfn "$root/dtcheck/s$seed/runs/dt_check-top0-s$seed" \
    "$root/dtcheck_random/s$seed/runs/dt_check-top0-s$seed"
  doctor-rl experiment alignment "${common[@]}" "${seeds[@]}" --methods dt_check --mode random \
    --out "$root/dtcheck_random/s$seed"
fi
