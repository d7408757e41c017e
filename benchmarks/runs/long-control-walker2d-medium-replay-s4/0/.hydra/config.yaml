algo:
  name: cql
env:
  name: walker2d
  gym_id: ${oscar_gym_id:${.name}}
  max_episode_steps: 1000
dataset:
  name: medium-replay
  source: auto
  path: null
  minari_id: null
  d4rl_url: http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2
  normalize_states: false
  max_transitions: null
  sha256: null
loss:
  num_qvalue_nets: 3
  gamma: 0.99
  tau: 0.005
  loss_function: l2
  num_random: 4
  alpha_init: 1.0
  fixed_alpha: false
  target_entropy: null
  deterministic_backup: false
  max_q_backup: false
  beta: 0.5
  with_lagrange: false
  lagrange_thresh: 0.0
train:
  steps: 100000
  batch_size: 256
  actor_lr: 0.0003
  critic_lr: 0.0003
  actor_hidden:
  - 128
  - 128
  critic_hidden:
  - 128
  - 128
  log_every: 500
  precision: fp32
  alpha_lr: 0.0003
  bc_steps: 0
  sampler: uniform
  priority_alpha: 0.6
  priority_beta: 0.4
  alpha_prime_lr: 0.0003
eval:
  every: 5000
  episodes: 10
checkpoint:
  every: 10000
  keep: 2
seed: 4
device: auto
num_threads: 1
compile: false
cudagraphs: false
logger: csv
resume: 'false'
lock_wait_s: null
progress: false
cql:
  next_state_actions: false
