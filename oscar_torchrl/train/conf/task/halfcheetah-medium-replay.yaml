# @package _global_
# env=halfcheetah dataset=medium-replay in one choice, so a multirun can sweep (env, dataset) pairs: +task=a,b,...
defaults:
  - override /env: halfcheetah
  - override /dataset: medium-replay
