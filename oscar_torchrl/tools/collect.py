"""A generator of D4RL-style datasets on Gymnasium v5 MuJoCo envs, following D4RL's recipes.

    python -m oscar_torchrl.tools.collect env=halfcheetah dataset=medium-replay sac_steps=100000 out=data.hdf5
    python -m oscar_torchrl.tools.collect env=halfcheetah dataset=medium+medium-replay out_dir=datasets/
    python -m oscar_torchrl.tools.collect env=hopper dataset=all out_dir=datasets/

One online SAC run (TorchRL's SACLoss, a Collector, GymEnv) yields every type:

- random: ``rollout_steps`` steps of a randomly initialised policy;
- medium: the SAC policy stopped early, at the first evaluation whose normalized
  score reaches ``medium_score`` (D4RL: about a third of expert), then rolled out
  for ``rollout_steps`` steps;
- medium-replay: the whole replay buffer up to that point;
- expert: the policy after ``sac_steps`` steps, rolled out for ``rollout_steps``;
- medium-expert: medium and expert rollouts, half each;
- full-replay: the whole replay buffer of the ``sac_steps`` of training.

Rollouts sample the stochastic policy, as D4RL's did. Files use D4RL's layout
(terminals = true terminations, timeouts = the 1000-step limit) and record in
``metadata/`` the env id, this package's version, the seed, the SAC steps and the
behaviour policy's mean return. If SAC never reaches ``medium_score``, medium is
taken from the final policy and the metadata says so.

The SAC run is the cost (docs/datasets.md gives its budget): run it in the background.
"""

from __future__ import annotations

import copy
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import hydra
import torch
from hydra.core.config_store import ConfigStore
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import SACLoss, SoftUpdate
from tqdm.auto import tqdm

from oscar_torchrl.atomic import remove_partial_writes
from oscar_torchrl.data.buffers import TED_KEYS
from oscar_torchrl.data.episodes import episode_returns
from oscar_torchrl.data.hdf5 import save_d4rl_hdf5
from oscar_torchrl.data.scores import env_family, normalized_score
from oscar_torchrl.data.sources import generated_file_name
from oscar_torchrl.envs import evaluate_policy, gym_id, make_env
from oscar_torchrl.modules.actor_critic import make_actor, make_critic
from oscar_torchrl.tasks import DATASET_TYPES
from oscar_torchrl.train.cli.entry import EXIT_USER_ERROR

log = logging.getLogger("oscar_torchrl.tools.collect")  # its __name__, also when run as __main__


@dataclass
class CollectConfig:
    env: str = "halfcheetah"
    dataset: str = "medium-replay"  # one of DATASET_TYPES, several joined by "+", or "all"
    seed: int = 0
    sac_steps: int = 100_000  # environment steps of SAC training (one update per step)
    medium_score: float = 40.0  # normalized score at which SAC is stopped for medium / medium-replay
    rollout_steps: int = 100_000  # transitions recorded for random / medium / expert
    init_random_steps: int = 5_000
    frames_per_batch: int = 1_000
    batch_size: int = 256
    hidden: List[int] = field(default_factory=lambda: [256, 256])
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    eval_every: int = 5_000
    eval_episodes: int = 3
    next_observations: bool = True  # store next_observations (larger files; none dropped on load)
    out: Optional[str] = None  # the file, for a single dataset type
    out_dir: str = "."  # where <env>-<type>-v5.hdf5 files go otherwise
    num_threads: Optional[int] = None


ConfigStore.instance().store(name="collect_config", node=CollectConfig)


def rollout(policy, gym_id: str, steps: int, seed: int) -> TensorDict:
    """``steps`` transitions of the stochastic policy, episodes reset at their ends."""
    collector = Collector(
        make_env(gym_id, seed=seed),
        policy,
        frames_per_batch=min(steps, 10_000),
        total_frames=steps,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,
    )
    batches = []
    with tqdm(total=steps, desc=f"rollout {gym_id}", unit="step", mininterval=10) as bar:
        for batch in collector:
            batches.append(batch.reshape(-1).select(*TED_KEYS).clone())
            bar.update(batch.numel())
    collector.shutdown()
    return cut_episode(torch.cat(batches)[:steps])


def cut_episode(data: TensorDict) -> TensorDict:
    """Marks the last transition as a timeout unless it terminates: the recording stops mid-episode there."""
    data = data.clone()
    last_terminated = data.get(("next", "terminated"))[-1]
    data.get(("next", "truncated"))[-1] |= ~last_terminated
    data.get(("next", "done"))[-1] = True
    return data


def mean_episode_return(data: TensorDict, max_episode_steps: int = 1000) -> float:
    """Mean return of the complete episodes in ``data``: those that terminate or reach the
    time limit. Episodes cut short by the recording are left out (all of it counts if
    no episode is complete)."""
    returns = episode_returns(data, complete_only=True, max_episode_steps=max_episode_steps)
    return returns.mean().item() if returns.numel() else data.get(("next", "reward")).sum().item()


def run_sac(cfg: CollectConfig, gym_id: str, stop_at_medium: bool):
    """Online SAC; returns (medium policy, medium replay, expert policy, full replay, info)."""
    torch.manual_seed(cfg.seed)
    env = make_env(gym_id, seed=cfg.seed)
    obs_dim, spec = env.observation_spec["observation"].shape[-1], env.action_spec
    actor = make_actor(obs_dim, spec, tuple(cfg.hidden))
    loss = SACLoss(
        actor, make_critic(obs_dim, spec.shape[-1], tuple(cfg.hidden)), num_qvalue_nets=2, loss_function="l2"
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    updater = SoftUpdate(loss, tau=cfg.tau)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    # the collector rounds total_frames up to whole batches: size the buffer so that it never wraps
    capacity = max(1, math.ceil(cfg.sac_steps / cfg.frames_per_batch) * cfg.frames_per_batch)
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=cfg.batch_size)
    eval_env = make_env(gym_id, seed=cfg.seed + 1)
    collector = Collector(
        env,
        actor,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=cfg.sac_steps,
        init_random_frames=cfg.init_random_steps,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,
    )
    medium_policy = medium_replay = None
    info = {"medium_reached_at": -1, "medium_eval_score": math.nan}
    frames = next_eval = 0
    for batch in collector:
        replay.extend(batch.reshape(-1).select(*TED_KEYS))
        frames += batch.numel()
        if frames >= cfg.init_random_steps:
            for _ in range(batch.numel()):
                out = loss(replay.sample())
                optimizer.zero_grad()
                (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
                optimizer.step()
                updater.step()
        collector.update_policy_weights_()
        if frames >= next_eval:
            next_eval += cfg.eval_every
            score = normalized_score(
                gym_id,
                sum(evaluate_policy(actor, eval_env, cfg.eval_episodes, seed=frames)) / cfg.eval_episodes,
            )
            log.info("SAC %s: %d env steps, eval normalized score %.1f", gym_id, frames, score)
            if medium_policy is None and score >= cfg.medium_score:
                medium_policy, medium_replay = copy.deepcopy(actor), cut_episode(replay[:])
                info.update(medium_reached_at=frames, medium_eval_score=score)
                if stop_at_medium:
                    break
    collector.shutdown()
    full_replay = cut_episode(replay[:])
    if medium_policy is None:
        log.warning(
            "SAC never reached normalized score %.1f in %d steps: medium uses the final policy",
            cfg.medium_score,
            frames,
        )
        medium_policy, medium_replay = copy.deepcopy(actor), full_replay
        info["medium_reached_at"] = frames
    info["sac_steps"] = frames
    return medium_policy, medium_replay, actor, full_replay, info


def collect(cfg: CollectConfig, command: str | None = None) -> dict[str, Path]:
    """Makes the requested dataset type(s) and writes them; returns {type: path}. ``command``, the
    command line that ran it, goes into each file's metadata.

    Each file is written whole or not at all (save_d4rl_hdf5 renames a complete temporary file into
    place); the temporary files of a generation killed before will be removed at the start, and the
    generation restarts from the beginning."""
    from oscar_torchrl import __version__

    family = env_family(cfg.env)
    env_id = gym_id(family)
    wanted = DATASET_TYPES if cfg.dataset == "all" else tuple(cfg.dataset.split("+"))
    unknown = [t for t in wanted if t not in DATASET_TYPES]
    if unknown:
        raise ValueError(
            f"unknown dataset type {unknown[0]!r}; choose one of {', '.join(DATASET_TYPES)} or all"
        )
    if cfg.out and len(wanted) > 1:
        raise ValueError("out= names one file; use out_dir= with dataset=all")
    paths = {
        kind: Path(cfg.out) if cfg.out else Path(cfg.out_dir) / generated_file_name(family, kind)
        for kind in wanted
    }
    for path in paths.values():
        remove_partial_writes(path.parent, path.name)  # a killed generation's temporary files
    datasets: dict[str, TensorDict] = {}
    info: dict = {"sac_steps": 0}
    if "random" in wanted:
        torch.manual_seed(cfg.seed)
        env = make_env(env_id, seed=cfg.seed)
        policy = make_actor(env.observation_spec["observation"].shape[-1], env.action_spec, tuple(cfg.hidden))
        datasets["random"] = rollout(policy, env_id, cfg.rollout_steps, cfg.seed + 2)
    if set(wanted) - {"random"}:
        only_medium = set(wanted) <= {"random", "medium", "medium-replay"}
        medium_policy, medium_replay, expert_policy, full_replay, info = run_sac(
            cfg, env_id, stop_at_medium=only_medium
        )
        if "medium-replay" in wanted:
            datasets["medium-replay"] = medium_replay
        if "full-replay" in wanted:
            datasets["full-replay"] = full_replay
        if {"medium", "medium-expert"} & set(wanted):
            datasets["medium"] = rollout(medium_policy, env_id, cfg.rollout_steps, cfg.seed + 3)
        if {"expert", "medium-expert"} & set(wanted):
            datasets["expert"] = rollout(expert_policy, env_id, cfg.rollout_steps, cfg.seed + 4)
        if "medium-expert" in wanted:
            half = cfg.rollout_steps // 2
            datasets["medium-expert"] = torch.cat(
                [
                    cut_episode(datasets["medium"][:half]),
                    cut_episode(datasets["expert"][: cfg.rollout_steps - half]),
                ]
            )
    written = {}
    for kind in wanted:
        data = datasets[kind]
        behaviour_return = mean_episode_return(data)
        metadata = {
            "env_id": env_id,
            "dataset_type": kind,
            "generator": f"oscar_torchrl {__version__} (oscar_torchrl.tools.collect)",
            "note": "D4RL-style dataset recorded on a Gymnasium v5 MuJoCo env; not one of D4RL's files",
            "seed": cfg.seed,
            "sac_steps": int(info["sac_steps"]) if kind != "random" else 0,
            "medium_reached_at": int(info.get("medium_reached_at", -1)),
            "behaviour_return": behaviour_return,
            "behaviour_normalized_score": float(normalized_score(env_id, behaviour_return)),
            "transitions": data.shape[0],
        }
        if command is not None:
            metadata["command"] = command
        path = paths[kind]
        if not cfg.next_observations:
            data = data.exclude(("next", "observation"))
        save_d4rl_hdf5(data, path, metadata=metadata)
        log.info(
            "wrote %s: %d transitions, behaviour return %.1f (normalized %.1f)",
            path,
            data.shape[0],
            behaviour_return,
            metadata["behaviour_normalized_score"],
        )
        written[kind] = path
    return written


@hydra.main(version_base="1.3", config_path=None, config_name="collect_config")
def main(cfg) -> None:
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    from hydra.core.hydra_config import HydraConfig

    command = " ".join(["python -m oscar_torchrl.tools.collect", *HydraConfig.get().overrides.task])
    try:
        collect(cfg, command)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":
    main()
