# @package _global_
defaults:
  - tiny/conservative
vae:
  steps: 50
