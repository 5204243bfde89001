#!/usr/bin/env bash
# One 16-hypothesis tree_attn controller of the tenth round, from nothing: the seven `study train`
# phases that its committed run directories record, chained by --init-from. The same phases as one
# resumable run: `study train --schedule recipe` (neural/schedules/recipe.json; `wide` for the
# 64-unit decoder); tests/benchmarks/test_recipe.py holds both to the committed runs' settings
# (results/hypotheses/runs/tree_attn_h16_d300_im6000*_oracle_sSEED/config.json, seed 0, 1 or 2).
#
#   experiments/hypotheses/recipe.sh SEED OUT [SCALE [EXTRA...]]
#
# SEED   the run's seed; the phases use SEED, SEED, SEED+10, ..., SEED+50 as the committed runs did
# OUT    a directory for the phases' runs: OUT/1_im6000, OUT/2_cont8000, ..., OUT/7_pool (the model)
# SCALE  divides every iteration count (default 1; e.g. 4000 for a smoke test of the chain)
# EXTRA  goes on every phase's command line after the recipe's own options, so it can override
#        them (e.g. --no-compile, --prefetch, --eval-set data/dev.parquet)
#
# The settings are the committed runs'; the numbers will not be theirs bit for bit (the code and
# the compiled kernels have changed since). At SCALE 1 it is 6000 imitation and 50000 robustness
# steps: the committed runs took 6.1 hours per seed, three at once on the 2 cores of the development
# machine (their logs' wall_s). A phase that is killed resumes
# when the script is rerun with the same arguments, and a finished one is left as it is (each phase
# is a `study train` run).
set -euo pipefail
if [[ $# -lt 2 ]]; then
    echo "usage: $0 SEED OUT [SCALE [EXTRA...]]" >&2
    exit 2
fi
seed=$1
out=$2
scale=${3:-1}
shift $(( $# < 3 ? $# : 3 ))
if ! [[ $seed =~ ^[0-9]+$ && $scale =~ ^[1-9][0-9]*$ ]]; then
    echo "$0: SEED must be a non-negative integer and SCALE a positive one" >&2
    exit 2
fi
py=${PYTHON:-.venv/bin/python}
steps() { echo $(( ($1 + scale - 1) / scale )); }  # at least one step

previous=""
phase() {  # NAME SEED_OFFSET, then its study train options
    local name=$1 offset=$2
    shift 2
    local init=()
    [[ -n $previous ]] && init=(--init-from "$previous")
    echo "== $name" >&2
    "$py" -m study.cli train --model tree_attn --hypotheses 16 --objective oracle \
        --demonstrations data/train_demos_300.parquet --eval-set data/test_main.parquet \
        --eval-every "$(steps 500)" --checkpoint-every "$(steps 500)" --compile \
        --seed $((seed + offset)) "${init[@]}" "$@" "${EXTRA[@]}" --out "$out/$name"
    previous=$out/$name
}

EXTRA=("$@")
mkdir -p "$out"
phase 1_im6000 0 --imitation-iterations "$(steps 6000)" --iterations "$(steps 8000)" --lr 1e-3 --lr-final 1e-4
phase 2_cont8000 0 --imitation-iterations 0 --iterations "$(steps 8000)" --lr 5.5e-4 --lr-final 1e-4
phase 3_cont16000 10 --imitation-iterations 0 --iterations "$(steps 8000)" --lr 5.5e-4 --lr-final 1e-4
phase 4_cont24000 20 --imitation-iterations 0 --iterations "$(steps 8000)" --lr 5.5e-4 --lr-final 1e-4
phase 5_b40 30 --imitation-iterations 0 --iterations "$(steps 8000)" --lr 3e-4 --lr-final 5e-5 \
    --beta-start 10 --beta-end 40
phase 6_b80 40 --imitation-iterations 0 --iterations "$(steps 8000)" --lr 2e-4 --lr-final 3e-5 \
    --beta-start 40 --beta-end 80
phase 7_pool 50 --imitation-iterations 0 --iterations "$(steps 2000)" --lr 1e-4 --lr-final 2e-5 \
    --beta-start 80 --beta-end 80 --train-pool data/train_demos_300.parquet --specs-per-variant 2
echo "the model: $out/7_pool/checkpoint.pt"
