# @package _global_
defaults:
  - quick/sac-n
