#!/usr/bin/env bash
# benchmarks/RESULTS.md's runs and report: every bundled dataset x the five algorithms x 3 seeds at
# the quick preset's sizes for 10k gradient steps, then OSCAR at beta = 1 and 5 on
# halfcheetah-medium-replay and walker2d-medium-replay (the paper's Table 3 with sac-n as beta = 0 and
# oscar as 0.5). Two joblib jobs of one thread each: about two and a half hours on 2 cores.
# Usage: bash benchmarks/results.sh [multirun dir (default multirun/results)]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-multirun/results}"
common=(hydra/launcher=joblib hydra.launcher.n_jobs=2 num_threads=1 progress=false
        +experiment=quick train.steps=10000 eval.every=2000 checkpoint.every=10000)
date -u +"start %F %T"
python train.py -m "${common[@]}" \
  +task=halfcheetah-medium,halfcheetah-medium-replay,hopper-medium-replay,walker2d-medium-replay \
  algo=oscar,cql,sac-n,td3bc,iql seed=0,1,2 hydra.sweep.dir="$out/main"
date -u +"main done %F %T"
python train.py -m "${common[@]}" +task=halfcheetah-medium-replay,walker2d-medium-replay algo=oscar \
  loss.beta=1,5 seed=0,1,2 hydra.sweep.dir="$out/beta"
date -u +"beta done %F %T"
python -m oscar_torchrl.sweep_report "$out/main" "$out/beta" --out benchmarks/results
# job 15: oscar on halfcheetah-medium-replay, seed 0 (the sweep's order: task, algo, seed)
python -m oscar_torchrl.plot_ood "$out/main/15" --alpha 5 --out benchmarks/results/ood_embedding.png
