"""OSCAR's trainer in a clone: python train.py env=halfcheetah dataset=medium-replay loss.beta=0.5

The same app as the ``oscar-train`` console script (oscar_torchrl/train/__main__.py);
Algorithm 1 is in oscar_torchrl/train/algorithm1/trainer.py, the configs in oscar_torchrl/train/conf/.
"""

from oscar_torchrl.train.__main__ import main

if __name__ == "__main__":
    main()
