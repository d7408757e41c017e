"""The installable app: a wheel built from the tree, installed into a temporary target and run from
outside the checkout: oscar-train on the bundled data, a user's --config-dir, a multirun and oscar-report."""

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, for_algo

SMALL = [
    "+task=halfcheetah-medium", "vae.steps=20", "train.steps=20", "train.log_every=10", "eval.every=20",
    "eval.episodes=1", "env.max_episode_steps=50", "train.actor_hidden=[16,16]", "train.critic_hidden=[16,16]",
    "loss.num_random=2", "train.batch_size=32", "num_threads=1", "progress=false",
]  # fmt: skip


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site dir, bin dir) of the wheel installed with pip --target; its dependencies are the venv's."""
    build = tmp_path_factory.mktemp("wheel")
    # from a copy of the tree without build/: setuptools builds in place, and a build/lib left by an
    # earlier build would put files the tree no longer has into the wheel
    source = tmp_path_factory.mktemp("source") / "oscar_torchrl"
    skipped = ("build", ".venv", ".git", "*.egg-info", "__pycache__", "multirun", "outputs", "benchmarks")
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*skipped))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(build), str(source)],
        check=True, capture_output=True,
    )  # fmt: skip
    (wheel,) = build.glob("oscar_torchrl-*.whl")
    site = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        check=True, capture_output=True,
    )  # fmt: skip
    return site, site / "bin"


def run_installed(installed, cwd, program, *args):
    site, bin_dir = installed
    return subprocess.run(
        [str(bin_dir / program), *args],
        cwd=cwd, capture_output=True, text=True, timeout=600,
        env={**os.environ, "PYTHONPATH": str(site)},
    )  # fmt: skip


@pytest.mark.slow
def test_the_wheel_trains_sweeps_reports_and_takes_a_users_config_dir(installed, tmp_path):
    site, _ = installed
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [sys.executable, "-c", "import oscar_torchrl; print(oscar_torchrl.__file__)"],
        cwd=elsewhere, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(site)},
    )  # fmt: skip
    assert where.stdout.startswith(str(site)), where.stdout  # the wheel's copy, not the checkout

    # oscar-train on the bundled dataset that ships in the wheel
    run = run_installed(installed, elsewhere, "oscar-train", *SMALL, "hydra.run.dir=run")
    assert run.returncode == 0, run.stderr[-3000:]
    assert "bundled halfcheetah-medium-v5" in run.stdout + run.stderr
    summary = json.loads((elsewhere / "run" / "summary.json").read_text())
    assert summary["algo"] == "oscar" and summary["steps"] == 20
    assert (elsewhere / "run" / "train.log").exists()

    # a user's own algo YAML, from a config dir of their own, takes effect
    (elsewhere / "my_conf" / "algo").mkdir(parents=True)
    (elsewhere / "my_conf" / "algo" / "gentle_cql.yaml").write_text(
        "# @package _global_\ndefaults:\n  - cql\nloss:\n  beta: 2.0\n"
    )
    mine = run_installed(
        installed,
        elsewhere,
        "oscar-train",
        "--config-dir",
        "my_conf",
        "algo=gentle_cql",
        *for_algo("cql", SMALL),
        "hydra.run.dir=mine",
    )
    assert mine.returncode == 0, mine.stderr[-3000:]
    summary = json.loads((elsewhere / "mine" / "summary.json").read_text())
    assert (summary["algo"], summary["beta"]) == ("cql", 2.0)

    # a two-job multirun, then the report over it
    sweep = run_installed(
        installed,
        elsewhere,
        "oscar-train",
        "-m",
        "algo=cql",
        "seed=0,1",
        *for_algo("cql", SMALL),
        "hydra.sweep.dir=sweep",
    )
    assert sweep.returncode == 0, sweep.stderr[-3000:]
    assert sorted(p.name for p in (elsewhere / "sweep").iterdir() if p.is_dir()) == ["0", "1"]
    report = run_installed(installed, elsewhere, "oscar-report", "sweep", "--resamples", "200")
    assert report.returncode == 0, report.stderr[-3000:]
    row = next(line for line in report.stdout.splitlines() if line.startswith("halfcheetah-medium "))
    assert row.split()[1] == "cql" and row.split()[-1] == "2"
