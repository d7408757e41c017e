# @package _global_
# +experiment=quick for OSCAR: SAC-N's (sac-n.yaml) and a shorter VAE fit
defaults:
  - quick/sac-n
vae:
  steps: 2000
