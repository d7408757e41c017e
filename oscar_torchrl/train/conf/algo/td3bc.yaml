# @package _global_
# TD3+BC through torchrl.objectives.TD3BCLoss, with the TD3+BC paper's settings: alpha 2.5, policy
# noise 0.2, noise clip 0.5, policy delay 2, 2 critics, MSE TD error, states standardized.
algo:
  name: td3bc
dataset:
  normalize_states: true
loss:
  num_qvalue_nets: 2
