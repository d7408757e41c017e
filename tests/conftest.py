import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault("RL_WARNINGS", "False")
if "PYTEST_XDIST_WORKER" in os.environ:
    # pytest -n: one thread per worker and per train.py it starts, so that workers share the cores
    # instead of slowing each other down (two 2-thread torch processes on 2 cores run ~10x slower)
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
else:
    torch.set_num_threads(min(2, torch.get_num_threads()))


def make_ted(n=64, obs_dim=5, act_dim=2, seed=0, episode_len=16):
    """A small TED-layout dataset with episodes of ``episode_len`` steps ending in timeouts."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    truncated[episode_len - 1 :: episode_len] = True
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, obs_dim, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[n],
    )


@pytest.fixture
def ted():
    return make_ted()


SEAMS = Path(__file__).parent / "seams"  # the fault seam (seams/sitecustomize.py), inert unless asked


def _train_env(env=None) -> dict:
    pythonpath = os.pathsep.join(filter(None, [str(SEAMS), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": pythonpath, **(env or {})}


_warm_train = None
WARM_TRAIN_LOG = Path(tempfile.gettempdir()) / f"warm_train.{os.getpid()}.log"


def _warm_train_process() -> subprocess.Popen:
    """This worker's seams/warm_train.py, started on first use: it forks each run from warm imports."""
    global _warm_train
    if _warm_train is None or _warm_train.poll() is not None:
        with WARM_TRAIN_LOG.open("a") as log:
            _warm_train = subprocess.Popen(
                [sys.executable, str(SEAMS / "warm_train.py")],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                cwd=ROOT,
                env=_train_env(),
            )
    return _warm_train


def run_train(*overrides, env=None, timeout=300, fresh=False):
    """train.py as a user runs it: a process of its own in the repository root, its stdout and
    stderr captured; ``env`` adds variables (``OSCAR_FAULT``... for the fault seam).

    The process is forked from a warm one (seams/warm_train.py) that has imported torch and the
    rest once; with ``fresh``, or an ``env`` beyond the fault seam's variables (which the imports
    could have read), it is a new interpreter, ``python train.py``.
    """
    argv = [str(ROOT / "train.py"), *overrides]
    if fresh or any(not key.startswith("OSCAR_") for key in env or {}):
        return subprocess.run(
            [sys.executable, *argv],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=_train_env(env),
        )
    request = {"argv": argv, "env": _train_env(env), "cwd": str(ROOT), "timeout": timeout}
    warm = _warm_train_process()
    warm.stdin.write(json.dumps(request) + "\n")
    warm.stdin.flush()
    line = warm.stdout.readline()
    if not line:
        raise RuntimeError(f"seams/warm_train.py ended without a reply (its log: {WARM_TRAIN_LOG})")
    reply = json.loads(line)
    if reply["timed_out"]:
        raise subprocess.TimeoutExpired(argv, timeout, reply["stdout"], reply["stderr"])
    return subprocess.CompletedProcess(argv, reply["returncode"], reply["stdout"], reply["stderr"])


def for_algo(algo: str, overrides) -> list[str]:
    """``overrides`` without the keys that ``algo``'s run config does not have (``vae.steps`` for a
    baseline, ``loss.num_random`` for TD3+BC): a run's config holds only its algorithm's nodes.
    An unknown ``algo`` gets them all (Hydra refuses the algo first)."""
    from omegaconf import OmegaConf

    from oscar_torchrl.train.algorithms import ALGORITHMS

    if algo not in ALGORITHMS:
        return list(overrides)
    schema = OmegaConf.structured(ALGORITHMS[algo].run_config)

    def has(key: str) -> bool:
        node = schema
        for part in key.split("."):
            if not OmegaConf.is_dict(node) or part not in node.keys():
                return False
            node = node._get_node(part)
        return True

    return [o for o in overrides if o.startswith(("+", "hydra")) or has(o.split("=", 1)[0])]


def run_report(*args):
    """``python -m oscar_torchrl.report ARGS`` (oscar-report) as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "oscar_torchrl.report", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )


def write_raw(path, **arrays):
    """An HDF5 file holding exactly ``arrays``, valid or not."""
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
    return path


def slow_conservative_term(loss, data, states, samples):
    """Eq. 8's form per critic, one state and one sample at a time, in float64:

    mean_s log (1/M) sum_j exp(Q_k(s, a_j) - log w_j) - mean_D Q_k(s, a).

    ``states`` (B_s, S) are where the samples are evaluated; ``samples`` is a list of
    (actions (n, B_s, A), log w (n, B_s)) groups, M their total count.
    """
    result = []
    for k in range(loss.num_qvalue_nets):
        critic = loss.qvalue_network

        def q(s, a, k=k, critic=critic):
            with loss.qvalue_network_params[k].to_module(critic):
                td = TensorDict({"observation": s[None], "action": a[None]}, [1])
                return critic(td)["state_action_value"].double().item()

        per_state = []
        for i in range(states.shape[0]):
            terms = [
                math.exp(q(states[i], actions[j, i]) - float(log_w[j, i]))
                for actions, log_w in samples
                for j in range(actions.shape[0])
            ]
            per_state.append(math.log(sum(terms) / len(terms)))
        q_data = (
            sum(q(data["observation"][i], data["action"][i]) for i in range(data.shape[0])) / data.shape[0]
        )
        result.append(sum(per_state) / len(per_state) - q_data)
    return torch.tensor(result, dtype=torch.float64)
