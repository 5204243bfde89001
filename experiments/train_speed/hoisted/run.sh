#!/usr/bin/env bash
# The runs of this folder, one after the other on an otherwise idle machine (README.md here).
set -euo pipefail
cd "$(dirname "$0")/../../.."
here=results/train_speed/hoisted
export OPENBLAS_NUM_THREADS=1
common=(--model tree_attn --objective paper --iterations 3000 --eval-every 250 --checkpoint-every 250
        --eval-set results/ablation/test_main_50.parquet)
for i in 1 2; do
    .venv/bin/python benchmarks/bench_train.py --per-variant 1 --paths eager compiled+prefetch compiled --rounds 4 --steps 3 \
        | tee "$here/bench_$i.txt"
done
for seed in 0 1; do
    tail=$([ "$seed" = 0 ] && echo "" || echo "_s$seed")
    rm -rf "$here/eager$tail" "$here/fast$tail"
    .venv/bin/python -m study.cli train "${common[@]}" --seed "$seed" --out "$here/eager$tail"
    .venv/bin/python -m study.cli train "${common[@]}" --seed "$seed" --compile --prefetch --out "$here/fast$tail"
done
rm -f "$here"/*/checkpoint.pt
.venv/bin/python -m experiments.train_speed.hoisted.plot
