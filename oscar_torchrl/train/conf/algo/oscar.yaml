# @package _global_
# OSCAR (Algorithm 1): OSCARLoss on D and D_ood. alpha and beta come from the dataset group (Appendix B).
algo:
  name: oscar
