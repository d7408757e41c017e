"""D4RL-format HDF5 files (h5py) <-> TensorDicts in TorchRL's TED layout.

D4RL's MuJoCo files hold ``observations`` (N, obs_dim), ``actions`` (N, act_dim),
``rewards`` (N,), ``terminals`` (N,), ``timeouts`` (N,), optionally
``next_observations`` (N, obs_dim), plus ``infos/*`` and ``metadata/*``.

The TED layout is one row per transition: ``observation``, ``action`` and under
``"next"``: ``observation``, ``reward`` (N, 1), ``done``, ``terminated``,
``truncated`` (N, 1). A timeout is a truncation, not a terminal: ``terminated``
comes from ``terminals`` only, so bootstrapping goes on through a timeout.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path

import h5py
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from oscar_torchrl.atomic import atomic_path

__all__ = [
    "ChecksumMismatch",
    "D4RLFormatError",
    "check_sha256",
    "file_sha256",
    "load_d4rl_hdf5",
    "save_d4rl_hdf5",
    "load_d4rl_metadata",
]

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, as ``sha256sum`` prints it."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class ChecksumMismatch(ValueError):
    """A file whose sha256 is not the one asked for: another file than the run names."""

    def __init__(self, path: str | os.PathLike, digest: str, expected: str) -> None:
        self.path, self.digest, self.expected = str(path), digest, expected
        super().__init__(
            f"{path}: its sha256 is {digest}, not dataset.sha256={expected}: it is not the file the run "
            "names (rebuild it with the command in its metadata, or drop dataset.sha256)"
        )


def check_sha256(path: str | os.PathLike, expected: str) -> None:
    """Raises :class:`ChecksumMismatch` unless the file's sha256 is ``expected`` (any case)."""
    digest = file_sha256(path)
    if digest != expected.lower():
        raise ChecksumMismatch(path, digest, expected)


class D4RLFormatError(ValueError):
    """A file that is not a valid D4RL-format dataset; the message names the file and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: {problem}")


def _read_array(file: h5py.File, key: str, path) -> np.ndarray:
    try:
        return file[key][()]
    except (OSError, RuntimeError, ValueError) as err:  # a truncated or corrupt dataset
        raise D4RLFormatError(path, f"cannot read '{key}' (truncated or corrupt file: {err})") from None


def _check(path, arrays: Mapping[str, np.ndarray]) -> int:
    ranks = {
        "observations": 2,
        "actions": 2,
        "next_observations": 2,
        "rewards": 1,
        "terminals": 1,
        "timeouts": 1,
    }
    for key, array in arrays.items():
        rank = ranks[key]
        if rank == 1 and array.ndim == 2 and array.shape[1] == 1:
            continue  # (N, 1) columns are accepted for the scalar keys
        if array.ndim != rank:
            raise D4RLFormatError(path, f"'{key}' must have rank {rank}, got shape {array.shape}")
    lengths = {key: array.shape[0] for key, array in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise D4RLFormatError(path, f"mismatched lengths: {lengths}")
    n = lengths["observations"]
    if n == 0:
        raise D4RLFormatError(path, "the dataset holds no transitions")
    if "next_observations" in arrays and arrays["next_observations"].shape != arrays["observations"].shape:
        raise D4RLFormatError(
            path,
            f"'next_observations' has shape {arrays['next_observations'].shape}, "
            f"'observations' {arrays['observations'].shape}",
        )
    for key in ("observations", "actions", "rewards", "next_observations"):
        if key not in arrays:
            continue
        if not np.issubdtype(arrays[key].dtype, np.number):
            raise D4RLFormatError(path, f"'{key}' is not numeric (dtype {arrays[key].dtype})")
        bad = ~np.isfinite(arrays[key])
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise D4RLFormatError(
                path, f"'{key}' holds {int(bad.sum())} NaN or inf values (first at row {row})"
            )
    return n


def load_d4rl_hdf5(path: str | os.PathLike) -> TensorDict:
    """Reads a D4RL-format HDF5 file into a TED TensorDict of batch size [N].

    Next states: where ``next_observations`` is stored it is used, and every
    transition is kept. Where it is not, s' = observations[i + 1] (as
    ``d4rl.qlearning_dataset`` does); a transition whose true next state is not
    in the file is dropped: the timeout steps (row i + 1 starts a new episode)
    and a final row that is not terminal. A terminal row keeps
    observations[i + 1] (or its own state for the last row) as a placeholder,
    since nothing bootstraps from it.

    ``terminated`` = terminals, ``truncated`` = timeouts and not terminal,
    ``done`` = terminated or truncated.

    Raises:
        D4RLFormatError: the file is missing, not HDF5, truncated, lacks a key,
            has mismatched lengths, the wrong rank, or NaN/inf values.
    """
    path = Path(path)
    if not path.exists():
        raise D4RLFormatError(path, "no such file")
    if path.is_dir():
        raise D4RLFormatError(path, "is a directory, not an HDF5 file")
    try:
        file = h5py.File(path, "r")
    except OSError as err:
        raise D4RLFormatError(path, f"not a readable HDF5 file ({err})") from None
    with file:
        missing = [key for key in REQUIRED_KEYS if key not in file]
        if missing:
            raise D4RLFormatError(path, f"missing key(s) {missing}; a D4RL file has {list(REQUIRED_KEYS)}")
        keys = list(REQUIRED_KEYS) + (["next_observations"] if "next_observations" in file else [])
        arrays = {key: _read_array(file, key, path) for key in keys}
    _check(path, arrays)

    obs = torch.as_tensor(arrays["observations"], dtype=torch.float32)
    actions = torch.as_tensor(arrays["actions"], dtype=torch.float32)
    rewards = torch.as_tensor(arrays["rewards"], dtype=torch.float32).reshape(-1, 1)
    terminals = torch.as_tensor(arrays["terminals"].astype(bool)).reshape(-1, 1)
    timeouts = torch.as_tensor(arrays["timeouts"].astype(bool)).reshape(-1, 1) & ~terminals
    if "next_observations" in arrays:
        next_obs = torch.as_tensor(arrays["next_observations"], dtype=torch.float32)
        keep = slice(None)
    else:
        next_obs = torch.cat([obs[1:], obs[-1:]])
        keep = ~timeouts.squeeze(-1)
        keep[-1] = bool(terminals[-1])
        if not keep.any():
            raise D4RLFormatError(
                path, "no transition has a next state (no next_observations, every step a timeout)"
            )
    data = TensorDict(
        {
            "observation": obs,
            "action": actions,
            "next": {
                "observation": next_obs,
                "reward": rewards,
                "done": terminals | timeouts,
                "terminated": terminals,
                "truncated": timeouts,
            },
        },
        batch_size=[obs.shape[0]],
    )
    return data[keep] if isinstance(keep, torch.Tensor) else data


def load_d4rl_metadata(path: str | os.PathLike) -> dict:
    """The ``metadata/*`` entries of a D4RL-format file, as Python values."""
    out = {}
    with h5py.File(path, "r") as file:
        group = file.get("metadata")
        if group is None:
            return out
        for key, dataset in group.items():
            value = dataset[()]
            if isinstance(value, bytes):
                value = value.decode()
            elif isinstance(value, np.generic):
                value = value.item()
            out[key] = value
    return out


def save_d4rl_hdf5(
    data: TensorDictBase, path: str | os.PathLike, metadata: Mapping[str, object] | None = None
) -> Path:
    """Writes a TED TensorDict as a gzip-compressed D4RL-format HDF5 file.

    ``terminals`` = next.terminated, ``timeouts`` = next.truncated and
    ``next_observations`` = next.observation (omitted when the TensorDict has
    none, for contiguous episodes), so :func:`load_d4rl_hdf5` gives the same
    transitions back. ``metadata`` entries go under ``metadata/``. The file
    is written to a temporary name and renamed into place, so an existing file is
    never left half-written.
    """
    path = Path(path)
    nxt = data.get("next")

    def column(tensor: torch.Tensor) -> np.ndarray:
        return tensor.detach().cpu().reshape(tensor.shape[0], -1).squeeze(-1).numpy()

    arrays = {
        "observations": data.get("observation").detach().cpu().float().numpy(),
        "actions": data.get("action").detach().cpu().float().numpy(),
        "rewards": column(nxt.get("reward").float()),
        "terminals": column(nxt.get("terminated").bool()),
        "timeouts": column(nxt.get("truncated").bool()),
    }
    if "observation" in nxt.keys():
        arrays["next_observations"] = nxt.get("observation").detach().cpu().float().numpy()
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as file:
        for key, array in arrays.items():
            file.create_dataset(key, data=array, compression="gzip")
        for key, value in (metadata or {}).items():
            file.create_dataset(f"metadata/{key}", data=value)
    return path
