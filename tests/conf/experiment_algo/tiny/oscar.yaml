# @package _global_
defaults:
  - tiny/sac-n
vae:
  steps: 50
