algo:
  name: td3bc
env:
  name: halfcheetah
  gym_id: HalfCheetah-v5
  max_episode_steps: 1000
dataset:
  name: medium-replay
  source: auto
  path: null
  minari_id: null
  d4rl_url: http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2
  normalize_states: true
  max_transitions: null
  sha256: null
loss:
  num_qvalue_nets: 2
  gamma: 0.99
  tau: 0.005
  loss_function: l2
train:
  steps: 300
  batch_size: 256
  actor_lr: 0.0003
  critic_lr: 0.0003
  actor_hidden:
  - 128
  - 128
  critic_hidden:
  - 128
  - 128
  log_every: 50
  precision: fp32
eval:
  every: 150
  episodes: 1
checkpoint:
  every: 10000
  keep: 2
seed: 0
device: auto
num_threads: 1
compile: false
cudagraphs: false
logger: csv
resume: 'false'
lock_wait_s: null
progress: false
td3bc:
  alpha: 2.5
  policy_noise: 0.2
  noise_clip: 0.5
  policy_delay: 2
