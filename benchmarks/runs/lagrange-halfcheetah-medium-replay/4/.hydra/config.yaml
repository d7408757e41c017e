algo:
  name: oscar
env:
  name: halfcheetah
  gym_id: ${oscar_gym_id:${.name}}
  max_episode_steps: 1000
dataset:
  name: medium-replay
  source: auto
  path: null
  minari_id: null
  d4rl_url: http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2
  normalize_states: false
vae:
  steps: 2000
  batch_size: 128
  lr: 0.001
  latent_dim: null
  hidden:
  - 128
  - 128
ood:
  alpha: ${oscar_appendix_b:alpha,${dataset.name}}
  pairing: independent
  chunk_size: 4096
loss:
  beta: 5.0
  num_random: 4
  num_qvalue_nets: 3
  gamma: 0.99
  tau: 0.005
  alpha_init: 1.0
  fixed_alpha: false
  target_entropy: null
  deterministic_backup: false
  loss_function: l2
  max_q_backup: false
  with_lagrange: true
  lagrange_thresh: 2.0
train:
  steps: 10000
  batch_size: 256
  actor_lr: 0.0003
  critic_lr: 0.0003
  alpha_lr: 0.0003
  actor_hidden:
  - 128
  - 128
  critic_hidden:
  - 128
  - 128
  log_every: 500
  precision: fp32
  alpha_prime_lr: 0.0003
  bc_steps: 0
  sampler: uniform
  priority_alpha: 0.6
  priority_beta: 0.4
eval:
  every: 2000
  episodes: 5
checkpoint:
  every: 10000
  keep: 2
cql:
  next_state_actions: false
td3bc:
  alpha: 2.5
  policy_noise: 0.2
  noise_clip: 0.5
  policy_delay: 2
iql:
  expectile: 0.7
  temperature: 3.0
  value_lr: 0.0003
  scale_rewards: true
seed: 1
device: auto
num_threads: 1
compile: false
cudagraphs: false
logger: csv
resume: 'false'
lock_wait_s: null
progress: false
