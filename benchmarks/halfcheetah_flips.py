"""The halfcheetah episodes in which the cheetah turns over, and a copy of a file without them.

    python benchmarks/halfcheetah_flips.py FILE [FILE ...] [--first N]
    python benchmarks/halfcheetah_flips.py FILE --drop-into OUT

For each D4RL-format HalfCheetah file (of its first ``N`` transitions, cut at an episode end, as
``dataset.max_transitions`` cuts them): the episodes, those in which the root's pitch (observation
1) passes pi/2 at some step, their returns and their share of the transitions. With
``--drop-into``, writes the file's transitions less those episodes to OUT, with the source's
metadata and a note that names what was dropped.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from oscar_torchrl.data.episodes import episode_ends, first_episodes
from oscar_torchrl.data.hdf5 import file_sha256, load_d4rl_hdf5, load_d4rl_metadata, save_d4rl_hdf5

PITCH = 1  # HalfCheetah-v5's observation 1 is the root's pitch (qpos[2]), in radians


def episode_index(data) -> torch.Tensor:
    """The index of each transition's episode."""
    ends = episode_ends(data).long()
    return torch.cumsum(ends, 0) - ends


def flipped_episodes(data) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(episode of each transition, whether each episode turns over, each episode's return)."""
    episode = episode_index(data)
    count = int(episode[-1]) + 1
    pitch = data.get("observation")[:, PITCH].abs()
    max_pitch = torch.zeros(count).scatter_reduce(0, episode, pitch, "amax")
    reward = data.get(("next", "reward")).reshape(-1).double()
    returns = torch.zeros(count, dtype=torch.float64).index_add_(0, episode, reward)
    return episode, max_pitch > math.pi / 2, returns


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
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--first", type=int, help="only the first N transitions, cut at an episode end")
    parser.add_argument("--drop-into", type=Path, help="write FILE less its turned-over episodes here")
    args = parser.parse_args()
    if args.drop_into is not None:
        if len(args.files) != 1:
            parser.error("--drop-into takes one FILE")
        drop_flipped(args.files[0], args.drop_into)
        return
    for path in args.files:
        describe(path, args.first)


if __name__ == "__main__":
    main()
