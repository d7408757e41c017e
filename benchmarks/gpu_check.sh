#!/usr/bin/env bash
# One GPU, under 8 minutes: the step-time benchmark (eager and CUDA graph) and a 20k-step
# training run at the paper's config, printing ms/step and the GPU's peak memory.
#   bash benchmarks/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
python benchmarks/step_time.py --device cuda --steps 200 --warmup 20
python benchmarks/step_time.py --device cuda --steps 200 --warmup 20 --cudagraphs
python benchmarks/ood_generation.py --naive-states 500 --device cuda --chunk 65536
# the beta = 0 ablation under a CUDA graph: its OOD diagnostic must not fork the CUDA generator
# during the capture (ConservativeLoss._random_stream_kept), for OSCAR and for CQL
for algo in oscar cql; do
  python train.py algo=$algo +experiment=quick loss.beta=0 device=cuda cudagraphs=true train.steps=300 \
    eval.every=300 eval.episodes=1 progress=false hydra.run.dir="$(mktemp -d)/beta0-$algo"
done
run_dir=$(mktemp -d)/run
start=$(date +%s)
python train.py env=halfcheetah dataset=medium-replay dataset.source=bundled device=cuda cudagraphs=true \
  train.steps=20000 eval.every=10000 eval.episodes=2 vae.steps=2000 progress=false hydra.run.dir="$run_dir"
end=$(date +%s)
python - "$run_dir" "$start" "$end" <<'PY'
import csv, json, sys
run_dir, start, end = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
summary = json.load(open(f"{run_dir}/summary.json"))
rates = [float(r["steps_per_s"]) for r in csv.DictReader(open(f"{run_dir}/metrics.csv")) if r["kind"] == "train"]
print(f"training run: 20k steps in {end - start} s wall (VAE, D_ood and evaluation included)")
print(f"  median {1000 / sorted(rates)[len(rates) // 2]:.2f} ms/step over the log intervals")
print(f"  peak GPU memory {summary.get('peak_gpu_memory_mb', float('nan')):.0f} MiB; final normalized score {summary['final_normalized_score']:.1f}")
PY
