"""The dataset resolver: path, D4RL cache, D4RL download (a real HTTP server on 127.0.0.1), Minari, bundled."""

import http.server
import json
import threading

import h5py
import numpy as np
import pytest
import torch
from conftest import make_ted

from oscar_torchrl import save_d4rl_hdf5
from oscar_torchrl.data.sources import DatasetNotFound, bundled_path, load_minari, resolve_dataset


@pytest.fixture(autouse=True)
def data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("OSCAR_DATA_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture
def d4rl_bytes(tmp_path):
    path = save_d4rl_hdf5(make_ted(n=300, obs_dim=11, act_dim=3), tmp_path / "served.hdf5")
    return path.read_bytes()


class Server:
    """A local HTTP server; ``routes`` maps a path to (declared length, body)."""

    def __init__(self):
        self.routes = {}
        self.requests = []
        routes, requests = self.routes, self.requests

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802
                requests.append(self.path)
                if self.path not in routes:
                    self.send_error(404)
                    return
                length, body = routes[self.path]
                self.send_response(200)
                self.send_header("Content-Length", str(length))
                self.end_headers()
                self.wfile.write(body)  # fewer bytes than declared: an interrupted transfer
                self.wfile.flush()
                self.close_connection = True

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = Server()
    yield s
    s.close()


def test_path_branch(tmp_path):
    path = save_d4rl_hdf5(make_ted(n=50, obs_dim=11, act_dim=3), tmp_path / "mine.hdf5")
    resolved = resolve_dataset("hopper", "medium", source="path", path=str(path))
    assert resolved.source == "path" and resolved.data.shape == (50,)
    assert str(path) in resolved.description
    with pytest.raises(DatasetNotFound, match="needs dataset.path"):
        resolve_dataset("hopper", "medium", source="path")


def test_cache_branch(data_dir):
    cached = save_d4rl_hdf5(
        make_ted(n=40, obs_dim=11, act_dim=3), data_dir / "d4rl" / "hopper_medium-v2.hdf5"
    )
    resolved = resolve_dataset("hopper", "medium", d4rl_url="http://127.0.0.1:9/none")
    assert resolved.source == "d4rl" and resolved.data.shape == (40,)
    assert (
        "D4RL hopper_medium-v2 from the cache" in resolved.description and str(cached) in resolved.description
    )


def test_download_branch_into_the_cache(server, d4rl_bytes, data_dir):
    server.routes["/hopper_medium_replay-v2.hdf5"] = (len(d4rl_bytes), d4rl_bytes)
    resolved = resolve_dataset("hopper", "medium-replay", d4rl_url=server.url, progress=False)
    assert resolved.source == "d4rl" and resolved.data.shape == (300,)
    assert f"downloaded from {server.url}/hopper_medium_replay-v2.hdf5" in resolved.description
    assert (data_dir / "d4rl" / "hopper_medium_replay-v2.hdf5").read_bytes() == d4rl_bytes
    # the second time it comes from the cache, without a request
    again = resolve_dataset("hopper", "medium-replay", d4rl_url=server.url, progress=False)
    assert "from the cache" in again.description and len(server.requests) == 1


@pytest.mark.parametrize("fault", ["interrupted", "corrupt", "missing"])
def test_failed_downloads_leave_nothing_and_say_what_was_tried(server, d4rl_bytes, data_dir, fault):
    name = "/hopper_expert-v2.hdf5"
    if fault == "interrupted":
        server.routes[name] = (len(d4rl_bytes), d4rl_bytes[: len(d4rl_bytes) // 3])
    elif fault == "corrupt":
        garbage = b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 40
        server.routes[name] = (len(garbage), garbage)
    with pytest.raises(DatasetNotFound) as info:
        resolve_dataset("hopper", "expert", source="d4rl", d4rl_url=server.url, progress=False)
    message = str(info.value)
    assert f"download from {server.url}{name} failed" in message
    assert "no D4RL file in the cache" in message and "dataset.path=" in message
    leftovers = list((data_dir / "d4rl").iterdir()) if (data_dir / "d4rl").exists() else []
    assert leftovers == []


def test_auto_falls_back_to_the_bundled_dataset(server):
    resolved = resolve_dataset("halfcheetah", "medium-replay", d4rl_url=server.url, progress=False)
    assert resolved.source == "bundled"
    assert resolved.description.startswith("bundled halfcheetah-medium-replay-v5 (D4RL-style, generated; ")
    assert server.requests == ["/halfcheetah_medium_replay-v2.hdf5"]


def test_nothing_found_is_a_clear_error(server):
    with pytest.raises(DatasetNotFound) as info:
        resolve_dataset("walker2d", "random", d4rl_url=server.url, progress=False)
    message = str(info.value)
    assert "no bundled dataset for walker2d-random" in message and "\n" not in message


@pytest.mark.parametrize(
    "env, dataset_type",
    [
        ("halfcheetah", "medium-replay"),
        ("halfcheetah", "medium"),
        ("hopper", "medium-replay"),
        ("walker2d", "medium-replay"),
    ],
)
def test_bundled_files_load_and_match_the_env(env, dataset_type):
    from oscar_torchrl.data.hdf5 import load_d4rl_metadata
    from oscar_torchrl.envs import gym_id, make_env

    path = bundled_path(env, dataset_type)
    assert path is not None, f"{env}-{dataset_type} is not bundled"
    resolved = resolve_dataset(env, dataset_type, source="bundled")
    data = resolved.data
    gym_env = make_env(gym_id(env))
    assert data["observation"].shape[-1] == gym_env.observation_spec["observation"].shape[-1]
    assert data["action"].shape[-1] == gym_env.action_spec.shape[-1]
    for key in ("observation", "action", ("next", "observation"), ("next", "reward")):
        assert torch.isfinite(data[key]).all()
    assert data["action"].abs().max() <= 1
    metadata = load_d4rl_metadata(path)
    assert metadata["env_id"] == gym_id(env) and "not one of D4RL's files" in metadata["note"]
    gym_env.close()


def write_minari(root, dataset_id, episodes, metadata=None):
    data_dir = root / dataset_id / "data"
    data_dir.mkdir(parents=True)
    with h5py.File(data_dir / "main_data.hdf5", "w") as f:
        for i, (obs, actions, terminal) in enumerate(episodes):
            group = f.create_group(f"episode_{i}")
            group["observations"] = obs
            group["actions"] = actions
            group["rewards"] = np.arange(len(actions), dtype=np.float32)
            group["terminations"] = np.array([False] * (len(actions) - 1) + [terminal])
            group["truncations"] = np.array([False] * (len(actions) - 1) + [not terminal])
    if metadata is not None:
        (data_dir / "metadata.json").write_text(json.dumps(metadata))


def test_minari_episodes_are_trimmed_and_aligned(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rng = np.random.default_rng(0)
    episodes = [
        (
            rng.standard_normal((5, 11)).astype(np.float32),
            rng.uniform(-1, 1, (4, 3)).astype(np.float32),
            True,
        ),
        (
            rng.standard_normal((4, 11)).astype(np.float32),
            rng.uniform(-1, 1, (3, 3)).astype(np.float32),
            False,
        ),
    ]
    write_minari(
        tmp_path / "minari",
        "mujoco/hopper/medium-v0",
        episodes,
        {"ref_min_score": -1.0, "ref_max_score": 9.0},
    )
    data, _ = load_minari("mujoco/hopper/medium-v0")
    assert data.shape == (7,)
    assert torch.equal(data["observation"][:4], torch.as_tensor(episodes[0][0][:-1]))
    assert torch.equal(data["next", "observation"][:4], torch.as_tensor(episodes[0][0][1:]))
    assert torch.equal(data["observation"][4:], torch.as_tensor(episodes[1][0][:-1]))
    assert data["next", "terminated"].squeeze(-1).tolist() == [False, False, False, True, False, False, False]
    assert data["next", "truncated"].squeeze(-1).tolist() == [False] * 6 + [True]

    resolved = resolve_dataset("hopper", "medium", source="minari", minari_id="mujoco/hopper/medium-v0")
    assert (resolved.ref_min_score, resolved.ref_max_score, resolved.score_reference) == (-1.0, 9.0, "Minari")
    assert (
        "Minari mujoco/hopper/medium-v0" in resolved.description
        and "Minari's references" in resolved.description
    )


def test_minari_without_references_uses_d4rls_and_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    obs = np.zeros((3, 11), dtype=np.float32)
    write_minari(tmp_path / "minari", "mine-v0", [(obs, np.zeros((2, 3), dtype=np.float32), True)])
    resolved = resolve_dataset("hopper", "medium", source="minari", minari_id="mine-v0")
    assert resolved.score_reference == "D4RL" and "as Minari has none" in resolved.description
    with pytest.raises(DatasetNotFound, match="no Minari dataset 'other-v0'"):
        resolve_dataset("hopper", "medium", source="minari", minari_id="other-v0")
