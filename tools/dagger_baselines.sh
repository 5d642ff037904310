#!/usr/bin/env bash
# The baselines of the closed-loop table, on the very data a DAgger run aggregated:
# PilotNet (the paper's baseline) and Deep Steering's no_feedback ablation, each trained from
# scratch on the expert-labelled demos (and their view twins) and every drive of rounds 1..R of that run.
#
#   tools/dagger_baselines.sh runs/dagger 4 runs/dagger_baselines
#
# They see the same frames and labels as the released model, but were not on-policy for
# themselves (the drives are the Deep Steering model's): a baseline at least as well served
# as the released model, never better.
set -euo pipefail
dagger=${1:?usage: $0 DAGGER_DIR ROUNDS OUT}
rounds=${2:?usage: $0 DAGGER_DIR ROUNDS OUT}
out=${3:?usage: $0 DAGGER_DIR ROUNDS OUT}
py=${PYTHON:-.venv/bin/python}
threads=${THREADS:-2}  # 1 where another job shares the two cores (torch threads then contend)
data=()
# the demonstrations, then their recovery-view twins where the run made them (--view-offset),
# in the run's own order
for d in "$dagger"/demos/seed_* "$dagger"/demos/views_seed_*; do
  [ -d "$d" ] && data+=(--data "expert:$d")
done
for r in $(seq 1 "$rounds"); do
  for d in "$dagger/round_$r"/drives/seed_*; do data+=(--data "expert:$d"); done
done
[ ${#data[@]} -gt 0 ] || { echo "$0: no drives under $dagger" >&2; exit 2; }
mkdir -p "$out"
only=${ONLY:-pilotnet,no_feedback}  # which of the two to train
if [[ ,$only, == *,pilotnet,* ]]; then
  "$py" -m invehicle.cli train --model pilotnet -o "$out/pilotnet" --epochs 4 --lr 3e-4 \
    --ema 0.99 --threads "$threads" --json "${data[@]}"
fi
if [[ ,$only, == *,no_feedback,* ]]; then
  "$py" -m invehicle.cli train --model deep_steering --ablation no_feedback \
    -o "$out/no_feedback" --epochs 4 --lr 3e-4 --ema 0.99 --threads "$threads" --json "${data[@]}"
fi
