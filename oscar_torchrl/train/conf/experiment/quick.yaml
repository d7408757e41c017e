# @package _global_
# A smoke run that finishes in minutes on a laptop CPU and still shows learning:
#   python train.py env=halfcheetah dataset=medium-replay +experiment=quick
# Smaller networks and fewer OOD action samples than the paper (Table A1), so its
# scores are not the paper's. The algorithms' own nodes: experiment_algo/quick/.
train:
  steps: 20000
  batch_size: 256
  actor_hidden: [128, 128]
  critic_hidden: [128, 128]
  log_every: 500
eval:
  every: 2000
  episodes: 5
checkpoint:
  every: 10000
