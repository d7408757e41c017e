"""benchmarks/q_trajectories.py: the data's discounted return that Q on the data is read against."""

import importlib.util
from pathlib import Path

import pytest
import torch
import yaml
from conftest import make_ted
from test_sweep_report import write_job

from oscar_torchrl.data.episodes import discounted_returns, episode_returns
from oscar_torchrl.data.hdf5 import save_d4rl_hdf5
from oscar_torchrl.report.runs import collect_jobs

_SCRIPT = Path(__file__).parents[1] / "benchmarks" / "q_trajectories.py"
_spec = importlib.util.spec_from_file_location("q_trajectories", _SCRIPT)
q_trajectories = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(q_trajectories)


def test_the_data_return_is_the_runs_datasets_mean_discounted_return(tmp_path, capsys):
    data = make_ted(n=48, obs_dim=17, act_dim=6, episode_len=16)
    data["observation"][1:] = data["next", "observation"][:-1]
    data["next", "reward"] = torch.linspace(0.0, 4.7, 48).unsqueeze(-1)
    save_d4rl_hdf5(data, tmp_path / "d.hdf5", {})
    for seed, gamma in ((0, 0.9), (1, 0.5)):
        write_job(tmp_path / "runs", str(seed), "cql", "halfcheetah-medium", seed, 1.0)
        job = tmp_path / "runs" / str(seed)
        dataset = {"name": "medium", "source": "path", "path": str(tmp_path / "d.hdf5"), "minari_id": None,
                   "d4rl_url": "http://127.0.0.1:9/none", "normalize_states": True}  # fmt: skip
        config = {"algo": {"name": "cql"}, "env": {"name": "halfcheetah"}, "dataset": dataset, "seed": seed,
                  "loss": {"gamma": gamma, "beta": 5.0}}  # fmt: skip
        (job / "config.yaml").write_text(yaml.safe_dump(config))
    jobs = sorted(collect_jobs(tmp_path / "runs"), key=lambda job: job.seed)
    cache = {}
    for job, gamma in zip(jobs, (0.9, 0.5)):
        # standardized states leave the rewards alone; each run's own gamma
        expected = float(discounted_returns(data, gamma).mean())
        assert q_trajectories.data_return(job, cache) == pytest.approx(expected)
    assert len(cache) == 2
    # IQL trains on rewards scaled by 1000 / (max - min episode return): its data return is in those
    write_job(tmp_path / "runs", "2", "iql", "halfcheetah-medium", 2, 1.0)
    iql_config = {**config, "algo": {"name": "iql"}, "seed": 2, "iql": {"scale_rewards": True}}
    (tmp_path / "runs" / "2" / "config.yaml").write_text(yaml.safe_dump(iql_config))
    (iql,) = [job for job in collect_jobs(tmp_path / "runs") if job.algo == "iql"]
    returns = episode_returns(data)
    scale = 1000.0 / float(returns.max() - returns.min())
    raw = float(discounted_returns(data, 0.5).mean())
    assert q_trajectories.data_return(iql, cache) == pytest.approx(raw * scale)
    assert q_trajectories.main([str(tmp_path / "runs"), "--data-return", "--steps", "1"]) == 0
    assert "data's discounted return" in capsys.readouterr().out
