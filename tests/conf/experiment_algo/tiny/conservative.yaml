# @package _global_
loss:
  num_random: 4
