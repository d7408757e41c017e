# @package _global_
# +experiment=quick for the SAC family (sac-n, and through their defaults cql and oscar):
# N = 4 policy actions (and uniform ones, in Eq. 8) instead of Table A1's 10
loss:
  num_random: 4
