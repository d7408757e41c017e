# @package _global_
# SAC with N critics, the paper's beta = 0 ablation (Table 3): see algorithms.SACN.
algo:
  name: sac-n
loss:
  beta: 0.0
