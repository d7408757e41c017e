"""``oscar-train`` and ``python -m oscar_torchrl.train``: the Hydra app, with the configs packaged in conf/.

oscar-train env=halfcheetah dataset=medium-replay loss.beta=0.5
oscar-train -m loss.beta=0.5,1,5 seed=0,1,2
oscar-train --config-dir my_conf algo=my_algo    # a user's own algo/, dataset/, experiment/ YAML
"""

import sys

import hydra

from oscar_torchrl.train.cli.config_groups import register_configs
from oscar_torchrl.train.cli.entry import EXIT_USER_ERROR, run_from_hydra
from oscar_torchrl.train.cli.sweep_keys import check_command_line
from oscar_torchrl.train.config import ConfigError

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def app(cfg) -> float:
    return run_from_hydra(cfg)


def main() -> None:
    """The command line checked for what Hydra would refuse without naming it, then the app."""
    try:
        check_command_line(sys.argv[1:])
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)
    app()


if __name__ == "__main__":
    main()
