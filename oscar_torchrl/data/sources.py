"""Where a dataset comes from: a path, the D4RL cache or download, a Minari dataset, or the bundled files.

``resolve_dataset(env, dataset_type, source=...)`` returns a :class:`OfflineDataset`
with the TED TensorDict, a one-line description naming the source, and the
reference scores to normalize with.

``auto`` tries, in order:

1. a D4RL file in the cache dir (``$OSCAR_DATA_DIR`` or ``~/.cache/oscar_torchrl``);
2. a download from D4RL's URL into that cache: a progress bar, a size check
   against Content-Length, a validity check, then an atomic rename, so an
   interrupted or corrupt download leaves nothing behind;
3. the dataset bundled with the package for that env and type.
"""

from __future__ import annotations

import json
import logging
import os
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import h5py
import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor
from tqdm.auto import tqdm

from oscar_torchrl.atomic import atomic_path
from oscar_torchrl.data.hdf5 import D4RLFormatError, load_d4rl_hdf5, load_d4rl_metadata
from oscar_torchrl.data.scores import D4RL_REF_SCORES, env_family
from oscar_torchrl.tasks import DATASET_TYPES, ENVIRONMENTS

__all__ = [
    "D4RL_BASE_URL",
    "DatasetNotFound",
    "OfflineDataset",
    "bundled_path",
    "bundled_tasks",
    "generated_file_name",
    "cache_dir",
    "d4rl_file_name",
    "download",
    "load_minari",
    "resolve_dataset",
]

log = logging.getLogger(__name__)

D4RL_BASE_URL = "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2"
SOURCES = ("auto", "d4rl", "minari", "path", "bundled")


class DatasetNotFound(ValueError):
    """No source had the dataset; the message says what was tried and how to fix it."""


@dataclass
class OfflineDataset:
    """D, where it came from and how its returns are normalized; standardized states keep their
    mean and std (the trainer's ``dataset.normalize_states``), which the eval env then applies."""

    data: TensorDict  # TED layout
    description: (
        str  # e.g. "bundled halfcheetah-medium-replay-v5 (D4RL-style, generated; 100,000 transitions)"
    )
    source: str
    ref_min_score: float
    ref_max_score: float
    score_reference: str = "D4RL"
    metadata: dict = field(default_factory=dict)
    state_mean: Tensor | None = None
    state_std: Tensor | None = None


def cache_dir() -> Path:
    return Path(os.environ.get("OSCAR_DATA_DIR") or Path.home() / ".cache" / "oscar_torchrl")


def d4rl_file_name(env: str, dataset_type: str) -> str:
    """D4RL's v2 file name: halfcheetah_medium_replay-v2.hdf5."""
    return f"{env}_{dataset_type.replace('-', '_')}-v2.hdf5"


def generated_file_name(env: str, dataset_type: str) -> str:
    """A dataset generated on the Gymnasium v5 env (the bundled ones, tools.collect's): D4RL's naming
    with the Gymnasium version, halfcheetah-medium-replay-v5.hdf5."""
    return f"{env}-{dataset_type}-v5.hdf5"


def bundled_path(env: str, dataset_type: str) -> Path | None:
    path = resources.files("oscar_torchrl.data") / "bundled" / generated_file_name(env, dataset_type)
    return Path(str(path)) if path.is_file() else None


def bundled_tasks() -> list[tuple[str, str]]:
    """The (env, dataset type) pairs of the registry with a bundled file."""
    return [(env, kind) for env in ENVIRONMENTS for kind in DATASET_TYPES if bundled_path(env, kind)]


def download(url: str, destination: Path, timeout: float = 30.0, progress: bool = True) -> Path:
    """Downloads ``url`` to ``destination`` atomically, checking its size and that it is a D4RL file.

    Raises OSError (network, size) or D4RLFormatError (content); neither leaves a file behind.
    """
    with atomic_path(destination, suffix=".part") as tmp:
        with urllib.request.urlopen(url, timeout=timeout) as response, tmp.open("wb") as out:
            expected = response.headers.get("Content-Length")
            expected = int(expected) if expected is not None else None
            received = 0
            with tqdm(
                total=expected,
                unit="B",
                unit_scale=True,
                desc=f"download {destination.name}",
                disable=not progress,
            ) as bar:
                while chunk := response.read(1 << 20):
                    out.write(chunk)
                    received += len(chunk)
                    bar.update(len(chunk))
        if expected is not None and received != expected:
            raise OSError(f"download of {url} is incomplete: {received} of {expected} bytes")
        load_d4rl_hdf5(tmp)  # refuse a corrupt file before it takes the final name
    return destination


def _references(env: str) -> tuple[float, float]:
    return D4RL_REF_SCORES[env_family(env)]


def _from_file(path: Path, description: str, source: str, env: str) -> OfflineDataset:
    data = load_d4rl_hdf5(path)
    low, high = _references(env)
    return OfflineDataset(
        data, description.format(n=data.shape[0]), source, low, high, metadata=load_d4rl_metadata(path)
    )


def _from_d4rl(
    env: str, dataset_type: str, base_url: str, tried: list[str], progress: bool
) -> OfflineDataset | None:
    name = d4rl_file_name(env, dataset_type)
    cached = cache_dir() / "d4rl" / name
    if cached.is_file():
        return _from_file(
            cached, f"D4RL {name[:-5]} from the cache {cached} ({{n:,}} transitions)", "d4rl", env
        )
    tried.append(f"no D4RL file in the cache ({cached})")
    url = f"{base_url.rstrip('/')}/{name}"
    try:
        download(url, cached, progress=progress)
    except (OSError, urllib.error.URLError, D4RLFormatError) as err:
        tried.append(f"download from {url} failed ({getattr(err, 'reason', err)})")
        return None
    return _from_file(cached, f"D4RL {name[:-5]} downloaded from {url} ({{n:,}} transitions)", "d4rl", env)


def _from_bundled(env: str, dataset_type: str, tried: list[str]) -> OfflineDataset | None:
    path = bundled_path(env, dataset_type)
    if path is None:
        tried.append(f"no bundled dataset for {env}-{dataset_type}")
        return None
    return _from_file(
        path, f"bundled {path.stem} (D4RL-style, generated; {{n:,}} transitions)", "bundled", env
    )


def load_minari(dataset_id: str, root: str | os.PathLike | None = None) -> tuple[TensorDict, dict]:
    """Reads a Minari dataset on disk into TED layout, trimming each episode's T+1 observation.

    Episode groups ``episode_{i}`` of ``<root>/<id>/data/main_data.hdf5`` hold T+1
    observations and T actions, rewards, terminations and truncations; row t's
    next state is observation t+1 of the same episode, so nothing crosses an
    episode boundary. Returns the data and the dataset's metadata (with
    ``ref_min_score``/``ref_max_score`` where Minari has them).
    """
    root = Path(root or os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")
    data_dir = root / dataset_id / "data"
    path = data_dir / "main_data.hdf5"
    if not path.is_file():
        raise DatasetNotFound(f"no Minari dataset {dataset_id!r} under {root} (expected {path})")
    metadata: dict = {}
    if (data_dir / "metadata.json").is_file():
        metadata = json.loads((data_dir / "metadata.json").read_text())
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("obs", "next_obs", "action", "reward", "terminated", "truncated")
    }
    try:
        with h5py.File(path, "r") as file:
            for key, value in file.attrs.items():
                metadata.setdefault(key, value.item() if isinstance(value, np.generic) else value)
            episodes = sorted(
                (k for k in file if k.startswith("episode_")), key=lambda k: int(k.split("_")[1])
            )
            for key in episodes:
                episode = file[key]
                obs = episode["observations"][()]
                steps = episode["actions"].shape[0]
                if obs.shape[0] != steps + 1:
                    raise D4RLFormatError(
                        path, f"{key} has {obs.shape[0]} observations for {steps} actions (expected T+1)"
                    )
                parts["obs"].append(obs[:-1])
                parts["next_obs"].append(obs[1:])
                parts["action"].append(episode["actions"][()])
                parts["reward"].append(episode["rewards"][()])
                parts["terminated"].append(episode["terminations"][()])
                parts["truncated"].append(episode["truncations"][()])
    except (OSError, KeyError) as err:
        raise D4RLFormatError(path, f"not a readable Minari file ({err})") from None
    if not parts["obs"]:
        raise D4RLFormatError(path, "the Minari dataset holds no episodes")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    terminated = torch.as_tensor(cat["terminated"].astype(bool)).reshape(-1, 1)
    truncated = torch.as_tensor(cat["truncated"].astype(bool)).reshape(-1, 1) & ~terminated
    data = TensorDict(
        {
            "observation": torch.as_tensor(cat["obs"], dtype=torch.float32),
            "action": torch.as_tensor(cat["action"], dtype=torch.float32),
            "next": {
                "observation": torch.as_tensor(cat["next_obs"], dtype=torch.float32),
                "reward": torch.as_tensor(cat["reward"], dtype=torch.float32).reshape(-1, 1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[cat["obs"].shape[0]],
    )
    for key in ("observation", "action", ("next", "reward")):
        if not torch.isfinite(data.get(key)).all():
            raise D4RLFormatError(path, f"{key} holds NaN or inf values")
    return data, metadata


def resolve_dataset(
    env: str,
    dataset_type: str,
    *,
    source: str = "auto",
    path: str | None = None,
    minari_id: str | None = None,
    d4rl_url: str = D4RL_BASE_URL,
    progress: bool = True,
) -> OfflineDataset:
    """Finds D for ``env`` (halfcheetah | hopper | walker2d) and ``dataset_type`` from ``source``."""
    if source not in SOURCES:
        raise DatasetNotFound(f"dataset.source must be one of {', '.join(SOURCES)}, got {source!r}")
    if path and source in ("auto", "path"):
        return _from_file(Path(path), f"{path} ({{n:,}} transitions)", "path", env)
    if source == "path":
        raise DatasetNotFound("dataset.source=path needs dataset.path=/path/to/file.hdf5")
    if source == "minari":
        if not minari_id:
            raise DatasetNotFound(
                "dataset.source=minari needs dataset.minari_id, e.g. mujoco/halfcheetah/medium-v0"
            )
        data, metadata = load_minari(minari_id)
        if "ref_min_score" in metadata and "ref_max_score" in metadata:
            low, high, reference = (
                float(metadata["ref_min_score"]),
                float(metadata["ref_max_score"]),
                "Minari",
            )
        else:
            (low, high), reference = _references(env), "D4RL"
        description = (
            f"Minari {minari_id} ({data.shape[0]:,} transitions; scores normalized with "
            f"{reference}'s references{'' if reference == 'Minari' else ', as Minari has none for it'})"
        )
        return OfflineDataset(data, description, "minari", low, high, reference, metadata)
    tried: list[str] = []
    resolved = None
    if source in ("auto", "d4rl"):
        resolved = _from_d4rl(env, dataset_type, d4rl_url, tried, progress)
    if resolved is None and source in ("auto", "bundled"):
        resolved = _from_bundled(env, dataset_type, tried)
        if resolved is not None and tried:
            log.info("dataset: falling back to the bundled file: %s", "; ".join(tried))
    if resolved is None:
        raise DatasetNotFound(
            f"no dataset for {env}-{dataset_type}: "
            + "; ".join(tried)
            + ". Fix: pass dataset.path=/path/to/file.hdf5, put D4RL's file in the cache dir"
            f" ({cache_dir() / 'd4rl'}), or use dataset.source=bundled with a bundled env and type"
        )
    return resolved
