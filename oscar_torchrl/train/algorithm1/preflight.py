"""What a run checks and opens before its first phase: the inputs, the device, the evaluation env
and the outputs (the checkpoint to resume from: checkpoint.open_checkpoints)."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from oscar_torchrl import run_files
from oscar_torchrl.atomic import atomic_write_text
from oscar_torchrl.data.sources import OfflineDataset
from oscar_torchrl.envs import make_env
from oscar_torchrl.train.algorithms import Algorithm, make_algorithm
from oscar_torchrl.train.config import ConfigError, check_config
from oscar_torchrl.train.run_dir.checkpoint import Checkpoint
from oscar_torchrl.train.run_dir.recording import MetricsRecorder, make_torchrl_logger

__all__ = [
    "resolve_device",
    "check_inputs",
    "set_up_device",
    "make_checked_eval_env",
    "open_outputs",
]

log = logging.getLogger(__name__)


def resolve_device(name: str) -> torch.device:
    """``device=``'s torch device: ``auto`` is CUDA where there is one."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name} but CUDA is not available")
    return torch.device(name)


def check_inputs(cfg: DictConfig, run_dir: Path) -> Algorithm:
    """The checks that need neither the dataset nor any work: the config, the dir, the env. A single
    run makes them once its callback holds the run dir's lock, a multirun job once it holds its
    own (entry.run_from_hydra), so that its error line is written under the lock. Returns the
    run's algorithm, holding ``cfg``."""
    check_config(cfg)
    algorithm = make_algorithm(cfg)
    algorithm.check()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"output dir {run_dir} cannot be written: {err.strerror or err}") from None
    try:
        OmegaConf.to_container(cfg.env, resolve=True)  # gym_id: the registry's unless overridden
    except Exception as err:  # noqa: BLE001 - omegaconf wraps the resolver's KeyError
        raise ConfigError(f"env.name={cfg.env.name!r}: {str(err).splitlines()[0]}") from None
    return algorithm


def set_up_device(cfg: DictConfig) -> torch.device:
    device = resolve_device(cfg.device)
    if cfg.cudagraphs and device.type != "cuda":
        raise ConfigError(f"cudagraphs=true needs a CUDA device, got device={cfg.device} ({device})")
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    return device


def make_checked_eval_env(cfg: DictConfig, dataset: OfflineDataset):
    """The evaluation env, refused if its state or action size is not the dataset's."""
    states, actions = dataset.data.get("observation"), dataset.data.get("action")
    env = make_env(cfg.env.gym_id, state_mean=dataset.state_mean, state_std=dataset.state_std)
    env_obs_dim, env_act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    if (env_obs_dim, env_act_dim) != (states.shape[-1], actions.shape[-1]):
        raise ConfigError(
            f"{dataset.description}: states of dim {states.shape[-1]} and actions of dim {actions.shape[-1]} "
            f"do not match {cfg.env.gym_id} ({env_obs_dim} and {env_act_dim})"
        )
    return env


def open_outputs(
    cfg: DictConfig, run_dir: Path, resumed: Checkpoint | None, columns: list[str]
) -> MetricsRecorder:
    """Every input is checked: the resolved config, and metrics.csv (of ``columns``, the algorithm's)
    cut back to the checkpoint resumed."""
    logger = make_torchrl_logger(cfg.logger, run_dir, f"{cfg.algo.name}-{cfg.env.name}-{cfg.dataset.name}")
    atomic_write_text(run_dir / run_files.CONFIG, OmegaConf.to_yaml(cfg, resolve=True))
    # an earlier attempt's outcome no longer holds: this attempt writes its own
    for name in (run_files.INTERRUPTED, run_files.ERROR, run_files.SUMMARY):
        (run_dir / name).unlink(missing_ok=True)
    recorder = MetricsRecorder(run_dir / run_files.METRICS, columns, logger)
    if resumed is not None:
        recorder.truncate_after(resumed.step)
    else:
        recorder.clear()  # rows of an attempt killed before its first checkpoint
    return recorder
