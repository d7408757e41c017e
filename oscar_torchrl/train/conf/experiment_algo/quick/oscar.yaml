# @package _global_
# +experiment=quick for OSCAR: the conservative ones (conservative.yaml) and a shorter VAE fit
defaults:
  - quick/conservative
vae:
  steps: 2000
