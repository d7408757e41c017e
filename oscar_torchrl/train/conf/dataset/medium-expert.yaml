# @package _global_
# Appendix B: alpha 0.005 and beta 5 for medium-expert and expert.
dataset:
  name: medium-expert
ood:
  alpha: 0.005
loss:
  beta: 5.0
