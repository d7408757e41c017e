# @package _global_
defaults:
  - tiny/sac-n
