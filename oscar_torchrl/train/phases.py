"""Algorithm 1's phases before the training loop, and the evaluation the loop calls.

- :func:`load_dataset`   D, in TorchRL's TED layout (optionally standardized);
- :func:`fit_vae`        the state VAE (Alg. 1 lines 2-5);
- :func:`build_ood`      D_ood, one perturbed state per dataset state (line 6), with the paper's
                         Table 2 statistics; :func:`draw_ood_states` its states alone, from its seed;
- :func:`evaluate`       the deterministic policy's return and normalized score.
"""

from __future__ import annotations

import dataclasses
import logging
import sys

import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from oscar_torchrl.data import D4RLFormatError, make_ood_buffer
from oscar_torchrl.data.episodes import first_episodes
from oscar_torchrl.data.hdf5 import check_sha256
from oscar_torchrl.data.scores import normalize_return
from oscar_torchrl.data.sources import OfflineDataset, resolve_dataset
from oscar_torchrl.envs import evaluate_policy
from oscar_torchrl.manifold import StateVAE, fit_state_vae, perturb_states, reconstruction_error
from oscar_torchrl.train import hooks, run_files
from oscar_torchrl.train.config import ConfigError
from oscar_torchrl.train.recording import MetricsRecorder
from oscar_torchrl.train.run_state import RunState

__all__ = ["STATE_STD_EPS", "load_dataset", "fit_vae", "draw_ood_states", "build_ood", "evaluate"]

log = logging.getLogger(__name__)

#: added to the dataset's state std when the states are standardized (dataset.normalize_states)
STATE_STD_EPS = 1e-3


# ---- D ---------------------------------------------------------------------------------------------


def load_dataset(dataset: DictConfig, env_name: str, progress: bool = False) -> OfflineDataset:
    """D for ``env_name`` from the ``dataset`` node's source (a path, D4RL's cache or URL, Minari,
    or the bundled files), checked and optionally standardized.

    Raises D4RLFormatError for actions outside [-1, 1] (refused, not rescaled), ChecksumMismatch for
    a file whose sha256 is not ``dataset.sha256``; ``dataset.max_transitions`` keeps the first episodes.
    """
    # an older run's config.yaml (plot_ood, conservative_push) has neither key
    sha256, max_transitions = dataset.get("sha256"), dataset.get("max_transitions")
    if sha256 is not None:
        check_sha256(dataset.path, sha256)
    resolved = resolve_dataset(
        env_name,
        dataset.name,
        source=dataset.source,
        path=dataset.path,
        minari_id=dataset.minari_id,
        d4rl_url=dataset.d4rl_url,
        progress=progress,
    )
    data = resolved.data
    if max_transitions is not None:
        try:
            data = first_episodes(data, max_transitions)
        except ValueError as err:
            raise ConfigError(
                f"dataset.max_transitions={max_transitions}: {resolved.description}: {err}"
            ) from None
        resolved = dataclasses.replace(
            resolved,
            description=f"{resolved.description}, its first {data.shape[0]:,} transitions "
            f"(dataset.max_transitions={max_transitions:,})",
        )
    action = data.get("action")
    if action.abs().max() > 1 + 1e-3:
        raise D4RLFormatError(
            resolved.description, f"actions must lie in [-1, 1], found values up to {action.abs().max():.4g}"
        )
    data.set("action", action.clamp(-1, 1))
    mean = std = None
    if dataset.normalize_states:
        mean = data.get("observation").mean(0)
        std = data.get("observation").std(0) + STATE_STD_EPS
        for key in ("observation", ("next", "observation")):
            data.set(key, (data.get(key) - mean) / std)
    log.info("dataset: %s", resolved.description)
    log.info(
        "states: %s; scores normalized with %s's references (%g, %g)",
        f"standardized with the dataset's mean and std, eps {STATE_STD_EPS:g} (alpha is in standardized units)"
        if mean is not None
        else "raw",
        resolved.score_reference,
        resolved.ref_min_score,
        resolved.ref_max_score,
    )
    return dataclasses.replace(resolved, data=data, state_mean=mean, state_std=std)


# ---- the VAE (Alg. 1, lines 2-5) -------------------------------------------------------------------


def fit_vae(
    vae_cfg: DictConfig,
    states: torch.Tensor,
    recorder: MetricsRecorder,
    device,
    *,
    seed: int,
    progress: bool,
    stop=None,
) -> StateVAE:
    """The state VAE, fitted with the ``vae`` node's sizes; its losses recorded 20 times.

    ``stop`` (a :class:`~oscar_torchrl.train.preemption.StopSignals`) is checked after each step:
    nothing is checkpointed yet, so a stop loses the fit and a resume starts it again.
    """
    bar = tqdm(total=vae_cfg.steps, desc="VAE", disable=not progress, dynamic_ncols=True)
    every = max(1, vae_cfg.steps // 20)
    run_hooks = hooks.current()

    def callback(step: int, losses: dict) -> None:
        bar.update(1)
        if stop is not None:
            stop.check(None)
        if step % every == 0 or step == vae_cfg.steps:
            bar.set_postfix(loss=f"{losses['loss']:.4g}")
            recorder.record(step, run_files.VAE, {f"{run_files.VAE_PREFIX}{k}": v for k, v in losses.items()})
        run_hooks.vae_step(step, vae_cfg.steps)

    vae = fit_state_vae(
        states,
        steps=vae_cfg.steps,
        batch_size=vae_cfg.batch_size,
        lr=vae_cfg.lr,
        seed=seed,
        device=device,
        callback=callback,
        latent_dim=vae_cfg.latent_dim,
        hidden=list(vae_cfg.hidden),
    )
    bar.close()
    return vae


# ---- D_ood (Alg. 1, line 6) ------------------------------------------------------------------------


def draw_ood_states(
    vae: StateVAE,
    states: torch.Tensor,
    alpha: float,
    ood_seed: int,
    device,
    *,
    chunk_size: int,
    compile: bool = False,
) -> torch.Tensor:
    """D_ood's states, one per state of ``states``, drawn from ``ood_seed`` on ``device``: the same
    seed, device and chunk size give the same states (a resume and tools/plot_ood rebuild a run's)."""
    generator = torch.Generator(device=device).manual_seed(ood_seed)
    return perturb_states(vae, states, alpha, generator=generator, chunk_size=chunk_size, compile=compile)


def build_ood(
    ood_cfg: DictConfig,
    states: torch.Tensor,
    vae: StateVAE,
    ood_seed: int,
    device,
    *,
    batch_size: int,
    compile: bool = False,
):
    """D_ood at the ``ood`` node's alpha, drawn from ``ood_seed``, and the paper's Table 2 statistics
    (l2 distance; VAE reconstruction error of D and D_ood)."""
    ood_states = draw_ood_states(
        vae, states, ood_cfg.alpha, ood_seed, device, chunk_size=ood_cfg.chunk_size, compile=compile
    )
    d_ood = make_ood_buffer(ood_states, batch_size, device=device)
    distance = (ood_states - states).norm(dim=-1)
    stats = {
        "min": distance.min().item(),
        "mean": distance.mean().item(),
        "median": distance.median().item(),
        "max": distance.max().item(),
        "recon_error_data": reconstruction_error(vae, states, ood_cfg.chunk_size).mean().item(),
        "recon_error_ood": reconstruction_error(vae, ood_states, ood_cfg.chunk_size).mean().item(),
    }
    log.info(
        "D_ood: %d states at l2 distance min %.6g / mean %.6g / median %.6g / max %.6g; "
        "VAE reconstruction error D %.4g vs D_ood %.4g",
        len(d_ood),
        stats["min"],
        stats["mean"],
        stats["median"],
        stats["max"],
        stats["recon_error_data"],
        stats["recon_error_ood"],
    )
    hooks.current().ood_built()
    return d_ood, stats


# ---- evaluation ------------------------------------------------------------------------------------


def evaluation_seed(cfg: DictConfig, step: int) -> int:
    """The env seed of the evaluation at ``step``: each evaluation sees other episodes, and a
    checkpoint's policy replays its own."""
    return cfg.seed + step


def evaluate(cfg: DictConfig, agent, env, recorder: MetricsRecorder, state: RunState) -> None:
    """``eval.episodes`` episodes of the deterministic policy at ``state.step``: recorded, kept in
    ``state`` and printed."""
    hooks.current().evaluation_starting(state.step)
    returns = torch.tensor(
        evaluate_policy(
            agent.policy,
            env,
            cfg.eval.episodes,
            max_steps=cfg.env.max_episode_steps,
            seed=evaluation_seed(cfg, state.step),
        )
    )
    mean = returns.mean().item()
    score = normalize_return(mean, *state.ref_scores)
    std = returns.std().item() if returns.numel() > 1 else 0.0
    recorder.record(state.step, run_files.EVAL, dict(zip(run_files.EVAL_COLUMNS, (mean, std, score))))
    state.record_evaluation(mean, score)
    tqdm.write(
        f"[eval] step {state.step:,}: return {mean:.1f} ± {std:.1f} over {returns.numel()} episodes, "
        f"normalized score {score:.1f} (best {state.best_score:.1f})",
        file=sys.stderr,
    )
