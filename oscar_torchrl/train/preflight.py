"""What a run checks and opens before its first phase: the inputs, the device, the checkpoints to
resume from, the evaluation env and the outputs."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from oscar_torchrl.atomic import atomic_write_text
from oscar_torchrl.data.sources import OfflineDataset
from oscar_torchrl.envs import make_env
from oscar_torchrl.train import run_files
from oscar_torchrl.train.algorithms import Algorithm, make_algorithm
from oscar_torchrl.train.checkpoint import CheckpointDir, UnsafeCheckpoint
from oscar_torchrl.train.config import ConfigError, check_config, check_resumable, resume_mode
from oscar_torchrl.train.recording import MetricsRecorder, make_torchrl_logger

__all__ = [
    "resolve_device",
    "check_inputs",
    "set_up_device",
    "open_checkpoints",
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
    """The checks that need neither the dataset nor the run dir's lock: the config, the dir, the env
    (before the lock, so that a bad override is reported at once, not after a lock wait). Returns
    the run's algorithm, holding ``cfg``."""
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


def open_checkpoints(
    cfg: DictConfig, run_dir: Path, algorithm: Algorithm, device
) -> tuple[CheckpointDir, run_files.Checkpoint | None]:
    """The run dir's checkpoints, and the newest good one under ``resume`` (None: start)."""
    checkpoints = CheckpointDir(run_dir / run_files.CHECKPOINTS, keep=cfg.checkpoint.keep)
    mode = resume_mode(cfg)
    if checkpoints.paths() and mode == "false":
        raise ConfigError(
            f"{run_dir} already holds checkpoints: pass resume=auto (or true) to continue it, "
            f"or choose another hydra.run.dir"
        )
    if checkpoints.paths() and (run_dir / run_files.CONFIG).exists():
        check_resumable(OmegaConf.load(run_dir / run_files.CONFIG), cfg, run_dir)
    checkpoints.remove_partial_writes()
    if mode == "false":
        return checkpoints, None
    payload = checkpoints.load_latest(map_location=device)
    if payload is None:
        log.info(
            "resume=%s: %s holds no usable checkpoint, starting from the beginning",
            mode,
            checkpoints.directory,
        )
        return checkpoints, None
    resumed = run_files.Checkpoint.from_payload(payload)
    log.info("resuming from step %d (%s)", resumed.step, checkpoints.path(resumed.step).name)
    if algorithm.uses_ood_states and resumed.vae is None:
        raise UnsafeCheckpoint(
            f"{checkpoints.path(resumed.step)} holds no VAE, which algo={algorithm.name} needs: it is "
            f"not a checkpoint of this run; move it away, or choose another hydra.run.dir"
        )
    return checkpoints, resumed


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


def open_outputs(cfg: DictConfig, run_dir: Path, resumed: run_files.Checkpoint | None) -> MetricsRecorder:
    """Every input is checked: the resolved config, and metrics.csv cut back to the checkpoint resumed."""
    logger = make_torchrl_logger(cfg.logger, run_dir, f"{cfg.algo.name}-{cfg.env.name}-{cfg.dataset.name}")
    atomic_write_text(run_dir / run_files.CONFIG, OmegaConf.to_yaml(cfg, resolve=True))
    # an earlier attempt's outcome no longer holds: this attempt writes its own
    for name in (run_files.INTERRUPTED, run_files.ERROR, run_files.SUMMARY):
        (run_dir / name).unlink(missing_ok=True)
    recorder = MetricsRecorder(run_dir / run_files.METRICS, logger)
    if resumed is not None:
        recorder.truncate_after(resumed.step)
    else:
        recorder.clear()  # rows of an attempt killed before its first checkpoint
    return recorder
