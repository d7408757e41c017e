"""OSCAR's trainer: python train.py env=halfcheetah dataset=medium-replay loss.beta=0.5

Algorithm 1 lives in oscar_torchrl/trainer.py; the configuration in conf/ and
oscar_torchrl/config.py.
"""

import hydra

from oscar_torchrl.config import register_configs
from oscar_torchrl.trainer import hydra_entry

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg) -> float:
    return hydra_entry(cfg)


if __name__ == "__main__":
    main()
