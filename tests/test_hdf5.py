"""D4RL-format HDF5 I/O and normalized scores."""

import h5py
import numpy as np
import pytest
import torch
from conftest import write_raw

from oscar_torchrl import (
    D4RLFormatError,
    load_d4rl_hdf5,
    load_d4rl_metadata,
    normalized_score,
    save_d4rl_hdf5,
)


def raw_d4rl(n=10, obs_dim=3, act_dim=2, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "observations": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "rewards": rng.standard_normal(n).astype(np.float32),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": np.zeros(n, dtype=bool),
    }


def test_round_trip(tmp_path, ted):
    path = save_d4rl_hdf5(ted, tmp_path / "d.hdf5", metadata={"env_id": "Hopper-v5", "seed": 3})
    back = load_d4rl_hdf5(path)
    assert (back == ted).all()
    assert load_d4rl_metadata(path) == {"env_id": "Hopper-v5", "seed": 3}
    with h5py.File(path) as f:
        assert f["observations"].compression == "gzip"
        assert f["rewards"].shape == (ted.shape[0],)


def test_timeouts_are_truncations_and_next_observations_are_used(tmp_path):
    raw = raw_d4rl()
    raw["next_observations"] = raw["observations"] + 1
    raw["timeouts"][4] = True
    raw["terminals"][7] = True
    data = load_d4rl_hdf5(write_raw(tmp_path / "d.hdf5", **raw))
    assert data.shape == (10,)  # nothing dropped when next_observations is stored
    assert torch.equal(data["next", "observation"], torch.as_tensor(raw["next_observations"]))
    assert data["next", "truncated"][4] and not data["next", "terminated"][4] and data["next", "done"][4]
    assert data["next", "terminated"][7] and not data["next", "truncated"][7]
    assert data["next", "terminated"].sum() == 1


def test_without_next_observations_transitions_without_a_next_state_are_dropped(tmp_path):
    raw = raw_d4rl()
    raw["timeouts"][4] = True  # row 5 starts a new episode
    raw["terminals"][7] = True
    data = load_d4rl_hdf5(write_raw(tmp_path / "d.hdf5", **raw))
    # row 4 (timeout) and row 9 (last, not terminal) have no true next state
    kept = [0, 1, 2, 3, 5, 6, 7, 8]
    assert torch.equal(data["observation"], torch.as_tensor(raw["observations"][kept]))
    assert torch.equal(data["next", "observation"][:4], torch.as_tensor(raw["observations"][1:5]))
    assert data["next", "terminated"].squeeze(-1).tolist() == [False] * 6 + [True, False]
    assert not data["next", "truncated"].any()


def corrupt_cases(tmp_path):
    raw = raw_d4rl()
    cases = {}
    (tmp_path / "text.hdf5").write_text("this is not HDF5")
    cases["not HDF5"] = (tmp_path / "text.hdf5", "not a readable HDF5")
    good = write_raw(tmp_path / "good.hdf5", **raw_d4rl(n=20000, obs_dim=20))
    blob = good.read_bytes()
    (tmp_path / "truncated.hdf5").write_bytes(blob[: len(blob) // 2])
    cases["truncated"] = (tmp_path / "truncated.hdf5", "truncated|not a readable HDF5")
    cases["missing key"] = (
        write_raw(tmp_path / "missing.hdf5", **{k: v for k, v in raw.items() if k != "timeouts"}),
        "missing key.*timeouts",
    )
    cases["mismatched lengths"] = (
        write_raw(tmp_path / "len.hdf5", **{**raw, "rewards": raw["rewards"][:-1]}),
        "mismatched lengths",
    )
    for bad in ("nan", "inf"):
        obs = raw["observations"].copy()
        obs[3, 1] = float(bad)
        cases[bad] = (
            write_raw(tmp_path / f"{bad}.hdf5", **{**raw, "observations": obs}),
            "NaN or inf.*row 3",
        )
    rewards = raw["rewards"].copy()
    rewards[2] = np.inf
    cases["inf reward"] = (
        write_raw(tmp_path / "infrew.hdf5", **{**raw, "rewards": rewards}),
        "'rewards' holds",
    )
    cases["wrong rank"] = (
        write_raw(tmp_path / "rank.hdf5", **{**raw, "observations": raw["observations"].ravel()}),
        "rank 2",
    )
    cases["missing file"] = (tmp_path / "nope.hdf5", "no such file")
    cases["directory"] = (tmp_path, "is a directory")
    return cases


CASES = [
    "not HDF5",
    "truncated",
    "missing key",
    "mismatched lengths",
    "nan",
    "inf",
    "inf reward",
    "wrong rank",
    "missing file",
    "directory",
]


@pytest.mark.parametrize("case", CASES)
def test_bad_file_raises_one_clear_error_naming_the_file(tmp_path, case):
    path, pattern = corrupt_cases(tmp_path)[case]
    with pytest.raises(D4RLFormatError, match=pattern) as info:
        load_d4rl_hdf5(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message


def test_save_replaces_atomically_and_leaves_no_temporary_file(tmp_path, ted):
    path = tmp_path / "d.hdf5"
    save_d4rl_hdf5(ted, path)
    save_d4rl_hdf5(ted[:10], path)
    assert load_d4rl_hdf5(path).shape == (10,)
    assert [p.name for p in tmp_path.iterdir()] == ["d.hdf5"]


def test_normalized_score_uses_d4rls_references():
    assert normalized_score("halfcheetah", -280.178953) == pytest.approx(0.0)
    assert normalized_score("halfcheetah-medium-replay-v2", 12135.0) == pytest.approx(100.0)
    assert normalized_score("Hopper-v5", (3234.3 - 20.272305) / 2) == pytest.approx(50.0, abs=1e-9)
    np.testing.assert_allclose(normalized_score("walker2d", [1.629008, 4592.3]), [0.0, 100.0])
    assert torch.allclose(
        normalized_score("walker2d-expert-v2", torch.tensor([4592.3])),
        torch.tensor([100.0], dtype=torch.float64),
    )
    with pytest.raises(ValueError, match="no D4RL reference"):
        normalized_score("ant", 1.0)
