"""``oscar-train`` and ``python -m oscar_torchrl.train``: the Hydra app, with the configs packaged in conf/.

oscar-train env=halfcheetah dataset=medium-replay loss.beta=0.5
oscar-train -m loss.beta=0.5,1,5 seed=0,1,2
oscar-train --config-dir my_conf algo=my_algo    # a user's own algo/, dataset/, experiment/ YAML
"""

import hydra

from oscar_torchrl.train.config_groups import register_configs
from oscar_torchrl.train.entry import run_from_hydra

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg) -> float:
    return run_from_hydra(cfg)


if __name__ == "__main__":
    main()
