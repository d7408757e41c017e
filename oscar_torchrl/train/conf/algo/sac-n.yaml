# @package _global_
# SAC with N critics: OSCARLoss with beta = 0 and no VAE or D_ood (the paper's beta = 0 ablation, Table 3).
algo:
  name: sac-n
loss:
  beta: 0.0
