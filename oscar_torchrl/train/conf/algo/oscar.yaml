# @package _global_
# OSCAR (Algorithm 1): OSCARLoss on D and D_ood. ood.alpha and loss.beta default to the dataset's Appendix B preset (config.APPENDIX_B).
algo:
  name: oscar
