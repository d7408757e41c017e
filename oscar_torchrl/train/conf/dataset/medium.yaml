# @package _global_
# Appendix B: alpha 0.01 and beta 0.5 for every dataset but medium-expert and expert.
dataset:
  name: medium
ood:
  alpha: 0.01
loss:
  beta: 0.5
