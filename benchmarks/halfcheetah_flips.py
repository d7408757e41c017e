"""The halfcheetah episodes in which the cheetah turns over, in a dataset or in a trained policy's
rollouts, and a copy of a dataset without them.

    python benchmarks/halfcheetah_flips.py FILE|RUN_DIR [...] [--first N] [--episodes K]
    python benchmarks/halfcheetah_flips.py FILE --drop-into OUT

An episode turns over when the root's pitch (observation 1) passes pi/2 at some step. For each
D4RL-format HalfCheetah FILE (of its first ``N`` transitions, cut at an episode end, as
``dataset.max_transitions`` cuts them): the episodes, those that turn over, their returns and
their share of the transitions. For each training RUN_DIR: its latest checkpoint's policy,
rolled out deterministically for K episodes from the seed of the evaluation at that step (so the
returns are that evaluation's), and which episodes turn over. With ``--drop-into``, writes the
FILE's transitions less its turned-over episodes to OUT, with the source's metadata and a note
that names what was dropped.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from oscar_torchrl.data.episodes import episode_index, episode_returns, first_episodes
from oscar_torchrl.data.hdf5 import file_sha256, load_d4rl_hdf5, load_d4rl_metadata, save_d4rl_hdf5

PITCH = 1  # HalfCheetah-v5's observation 1 is the root's pitch (qpos[2]), in radians


def flipped_episodes(data) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(episode of each transition, whether each episode turns over, each episode's return)."""
    episode = episode_index(data)
    count = int(episode[-1]) + 1
    pitch = data.get("observation")[:, PITCH].abs()
    max_pitch = torch.zeros(count).scatter_reduce(0, episode, pitch, "amax")
    return episode, max_pitch > math.pi / 2, episode_returns(data)


def describe(path: Path, first: int | None) -> None:
    data = load_d4rl_hdf5(path)
    if first is not None:
        data = first_episodes(data, first)
    episode, flipped, returns = flipped_episodes(data)
    share = flipped[episode].float().mean().item()
    print(f"{path} ({data.shape[0]:,} transitions, {flipped.numel()} episodes)")
    print(
        f"  returns: mean {returns.mean():.1f}, min {returns.min():.1f}; turned over: "
        f"{int(flipped.sum())} episodes ({share:.2%} of the transitions)"
    )
    for index in flipped.nonzero().squeeze(-1).tolist():
        print(f"    episode {index}: return {returns[index]:.1f}")


def policy_rollouts(run_dir: Path, episodes: int) -> tuple[str, int, list[tuple[float, float]]]:
    """(algorithm, checkpoint step, [(return, max |pitch|) per episode]) of a run dir's latest
    checkpoint, from the seed phases.evaluate used at that step."""

    from oscar_torchrl import run_files
    from oscar_torchrl.envs import deterministic_rollouts
    from oscar_torchrl.train.algorithm1.phases import evaluation_seed, load_dataset
    from oscar_torchrl.train.algorithm1.preflight import make_checked_eval_env
    from oscar_torchrl.train.algorithms import make_algorithm
    from oscar_torchrl.train.run_dir.checkpoint import Checkpoint, CheckpointDir
    from oscar_torchrl.train.run_dir.saved_config import read_run_config

    cfg = read_run_config(run_dir / run_files.CONFIG)
    checkpoint = Checkpoint.from_payload(
        CheckpointDir(run_dir / run_files.CHECKPOINTS).load_latest(map_location="cpu")
    )
    dataset = load_dataset(cfg.dataset, cfg.env.name)
    env = make_checked_eval_env(cfg, dataset)
    agent = make_algorithm(cfg).make_agent(dataset.data.get("observation").shape[-1], env.action_spec, "cpu")
    agent.loss.load_state_dict(checkpoint.loss)
    rollouts = deterministic_rollouts(
        agent.policy,
        env,
        episodes,
        max_steps=cfg.env.max_episode_steps,
        seed=evaluation_seed(cfg, checkpoint.step),
    )
    env.close()
    lines = []
    for rollout in rollouts:
        pitch = rollout.get("observation")[:, PITCH]
        if dataset.state_std is not None:  # the env's observations are the normalized ones
            pitch = pitch * dataset.state_std[PITCH] + dataset.state_mean[PITCH]
        lines.append((rollout.get(("next", "reward")).sum().item(), pitch.abs().max().item()))
    return cfg.algo.name, checkpoint.step, lines


def describe_policy(run_dir: Path, episodes: int) -> None:
    algo, step, lines = policy_rollouts(run_dir, episodes)
    flipped = sum(max_pitch > math.pi / 2 for _, max_pitch in lines)
    print(f"{run_dir} ({algo}, step {step:,}): {flipped} of {episodes} episodes turn over")
    for index, (episode_return, max_pitch) in enumerate(lines):
        print(f"    episode {index}: return {episode_return:.1f}, max |pitch| {max_pitch:.2f}")


def drop_flipped(source: Path, out: Path) -> None:
    data = load_d4rl_hdf5(source)
    episode, flipped, _ = flipped_episodes(data)
    dropped = flipped.nonzero().squeeze(-1).tolist()
    metadata = load_d4rl_metadata(source)
    metadata["note"] = (
        f"{metadata.get('note', '')} | {source.name} (sha256 {file_sha256(source)}) less its "
        f"episodes {dropped}, in which the cheetah turns over (benchmarks/halfcheetah_flips.py)"
    )
    kept = data[~flipped[episode]]
    metadata["transitions"] = kept.shape[0]
    save_d4rl_hdf5(kept, out, metadata)
    print(f"{out}: {kept.shape[0]:,} transitions, episodes {dropped} dropped; sha256 {file_sha256(out)}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("paths", nargs="+", type=Path, help="D4RL-format files or training run dirs")
    parser.add_argument("--first", type=int, help="only the first N transitions, cut at an episode end")
    parser.add_argument("--episodes", type=int, default=5, help="a run dir's rollouts (default 5)")
    parser.add_argument("--drop-into", type=Path, help="write FILE less its turned-over episodes here")
    args = parser.parse_args()
    if args.drop_into is not None:
        if len(args.paths) != 1 or args.paths[0].is_dir():
            parser.error("--drop-into takes one FILE")
        drop_flipped(args.paths[0], args.drop_into)
        return
    for path in args.paths:
        if path.is_dir():
            describe_policy(path, args.episodes)
        else:
            describe(path, args.first)


if __name__ == "__main__":
    main()
