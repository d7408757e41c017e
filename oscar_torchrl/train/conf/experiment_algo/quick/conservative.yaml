# @package _global_
# +experiment=quick for the conservative algorithms (through their defaults, cql and oscar):
# N = 4 uniform and 4 policy actions in Eq. 8 instead of Table A1's 10
loss:
  num_random: 4
