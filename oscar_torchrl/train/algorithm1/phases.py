"""The phases every algorithm shares: D before the training loop, and the evaluation the loop calls.

- :func:`load_dataset`   D, in TorchRL's TED layout (optionally standardized);
- :func:`evaluate`       the deterministic policy's return and normalized score, and the
                         algorithm's estimation check (the SAC family's Q against the soft return).

OSCAR's own phases, the state VAE and D_ood (Alg. 1 lines 2-6), are its algorithm's
(:mod:`oscar_torchrl.train.algorithms.oscar`).
"""

from __future__ import annotations

import dataclasses
import logging
import sys

import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from oscar_torchrl import run_files
from oscar_torchrl.data import D4RLFormatError
from oscar_torchrl.data.episodes import first_episodes
from oscar_torchrl.data.hdf5 import check_sha256
from oscar_torchrl.data.scores import normalize_return
from oscar_torchrl.data.sources import OfflineDataset, resolve_dataset
from oscar_torchrl.envs import evaluate_policy
from oscar_torchrl.train.config import ConfigError
from oscar_torchrl.train.run_dir import hooks
from oscar_torchrl.train.run_dir.recording import MetricsRecorder
from oscar_torchrl.train.run_dir.run_state import RunState

__all__ = ["STATE_STD_EPS", "evaluation_seed", "load_dataset", "evaluate"]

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


# ---- evaluation ------------------------------------------------------------------------------------


def evaluation_seed(cfg: DictConfig, step: int) -> int:
    """The env seed of the evaluation at ``step``: each evaluation sees other episodes, and a
    checkpoint's policy replays its own."""
    return cfg.seed + step


def evaluate(algorithm, agent, env, recorder: MetricsRecorder, state: RunState) -> None:
    """``eval.episodes`` episodes of the deterministic policy at ``state.step``, then the algorithm's
    estimation check (``Algorithm.estimation_check``, its episodes after the scored ones, from the
    same seed): recorded, the score kept in ``state`` and printed."""
    cfg = algorithm.cfg
    hooks.current().evaluation_starting(state.step)
    seed = evaluation_seed(cfg, state.step)
    returns = torch.tensor(
        evaluate_policy(agent.policy, env, cfg.eval.episodes, max_steps=cfg.env.max_episode_steps, seed=seed)
    )
    mean = returns.mean().item()
    score = normalize_return(mean, *state.ref_scores)
    std = returns.std().item() if returns.numel() > 1 else 0.0
    estimation = algorithm.estimation_check(agent, env, seed)
    recorder.record(
        state.step, run_files.EVAL, {**dict(zip(run_files.EVAL_COLUMNS, (mean, std, score))), **estimation}
    )
    state.record_evaluation(mean, score)
    bias = f", Q bias {estimation['q_bias']:+.3f}" if "q_bias" in estimation else ""
    tqdm.write(
        f"[eval] step {state.step:,}: return {mean:.1f} ± {std:.1f} over {returns.numel()} episodes, "
        f"normalized score {score:.1f} (best {state.best_score:.1f}){bias}",
        file=sys.stderr,
    )
