# @package _global_
# IQL through torchrl.objectives.IQLLoss, with the IQL paper's locomotion settings: expectile 0.7,
# inverse temperature 3.0, 2 critics, rewards scaled by 1000 / (max - min episode return).
algo:
  name: iql
loss:
  num_qvalue_nets: 2
