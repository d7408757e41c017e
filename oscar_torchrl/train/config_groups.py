"""The config groups that conf/config.yaml's defaults list names and no YAML file holds: stored in
Hydra's ConfigStore from the registries, so that each list has one home."""

from hydra.core.config_store import ConfigStore

from oscar_torchrl.data.sources import bundled_tasks
from oscar_torchrl.tasks import DATASET_TYPES, ENVIRONMENTS
from oscar_torchrl.train.algorithms import ALGORITHMS

__all__ = ["register_configs"]


def register_configs() -> None:
    """Stores the groups conf/config.yaml's defaults list names: ``algo`` (each algorithm's run
    config, the whole run's schema), ``env`` (each registry env), ``dataset`` (each D4RL dataset
    type) and ``task`` (each bundled env and dataset pair, for sweeping pairs:
    ``+task=halfcheetah-medium,hopper-medium-replay``)."""
    store = ConfigStore.instance()
    for name, algorithm in ALGORITHMS.items():
        store.store(group="algo", name=name, node=algorithm.run_config, package="_global_")
    for env in ENVIRONMENTS:
        store.store(group="env", name=env, node={"name": env})
    for dataset in DATASET_TYPES:
        store.store(group="dataset", name=dataset, node={"name": dataset})
    for env, dataset in bundled_tasks():
        defaults = [{"override /env": env}, {"override /dataset": dataset}]
        store.store(group="task", name=f"{env}-{dataset}", node={"defaults": defaults}, package="_global_")
