# @package _global_
# +experiment=quick for the conservative algorithms: N = 4 uniform and 4 policy actions in Eq. 8
# instead of Table A1's 10. An algorithm without a quick preset of its own (cql, a new variant)
# runs with this one, its family's (config_groups.experiment_preset); oscar.yaml extends it.
loss:
  num_random: 4
