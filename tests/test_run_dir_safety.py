"""Run dirs that are safe to share and copy: checkpoints that cannot run code, one process per run dir,
and a full disk reported as one line, each through the real train.py."""

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest
import torch
from conftest import ROOT, for_algo, make_ted
from conftest import run_train as train

from oscar_torchrl import save_d4rl_hdf5
from oscar_torchrl.train.run_dir.checkpoint import CheckpointDir

TINY = [
    "env=hopper", "dataset=medium", "vae.steps=40", "eval.every=60", "eval.episodes=1",
    "train.log_every=30", "checkpoint.every=60", "train.actor_hidden=[32,32]", "train.critic_hidden=[32,32]",
    "vae.hidden=[32,32]", "loss.num_random=4", "train.batch_size=64", "num_threads=1", "progress=false",
]  # fmt: skip


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    return save_d4rl_hdf5(
        make_ted(n=400, obs_dim=11, act_dim=3, episode_len=100), tmp_path_factory.mktemp("d") / "h.hdf5"
    )


def start_train(*overrides):
    return subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *overrides],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def wait_for(predicate, process=None, timeout=120):
    deadline = time.time() + timeout
    while not predicate():
        assert process is None or process.poll() is None, "the run ended too soon"
        assert time.time() < deadline, "timed out"
        time.sleep(0.02)


def error_lines(result):
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    return [line for line in result.stderr.splitlines() if line.startswith("error: ")]


class Booby:
    """Unpickling this runs ``touch <marker>``."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.slow
def test_a_booby_trapped_checkpoint_never_runs_and_is_never_resumed_from(tmp_path, data_file):
    run_dir, marker = tmp_path / "run", tmp_path / "marker"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    assert train(*args, "train.steps=60").returncode == 0
    trap = run_dir / "checkpoints" / "step_999999999.pt"
    torch.save({"step": 999999999, "loss": Booby(marker)}, trap)

    resumed = train(*args, "train.steps=120", "resume=auto")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert not marker.exists()
    output = resumed.stdout + resumed.stderr
    assert f"checkpoint {trap} is not a plain-data checkpoint" in output
    assert "resuming from step 60 (step_000000060.pt)" in output

    # a run dir holding only such a file is refused, not started afresh over it
    only_trap = tmp_path / "only_trap"
    (only_trap / "checkpoints").mkdir(parents=True)
    shutil.copy(trap, only_trap / "checkpoints" / trap.name)
    refused = train(*TINY, f"dataset.path={data_file}", f"hydra.run.dir={only_trap}", "resume=auto")
    assert refused.returncode == 2 and not marker.exists()
    (line,) = error_lines(refused)
    assert "holds no checkpoint that loads safely" in line and "move the checkpoints away" in line
    assert not (only_trap / "metrics.csv").exists()


def test_a_checkpoint_holds_plain_data_only(tmp_path):
    with pytest.raises(TypeError, match=r"checkpoint\['loss'\] is a Booby"):
        CheckpointDir(tmp_path).save({"step": 1, "loss": Booby(tmp_path / "m")}, 1)
    assert not list(tmp_path.iterdir())


def holder(run_dir):
    lock = run_dir / "run.lock"
    return lock.exists() and lock.read_text().startswith("pid ")


@pytest.mark.slow
def test_a_second_process_is_refused_and_a_waiting_one_takes_over(tmp_path, data_file):
    run_dir = tmp_path / "run"
    # long enough that the first run is still training while the others start
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}", "eval.every=1000"]
    first = start_train(*args, "train.steps=3000")
    wait_for(lambda: holder(run_dir) and (run_dir / "metrics.csv").exists(), first)

    second = train(*args, "train.steps=3000", "seed=1")
    gave_up = train(*args, "train.steps=3000", "resume=auto", "lock_wait_s=0.5")
    assert first.poll() is None, "the first run ended before the others could meet it"
    assert second.returncode == 2
    (line,) = error_lines(second)
    assert f"{run_dir.resolve()} is in use by pid {first.pid} on {socket.gethostname()}" in line
    assert "seed=1" not in (run_dir / ".hydra" / "overrides.yaml").read_text()  # it wrote nothing
    assert gave_up.returncode == 2 and "after waiting 0.5 s" in error_lines(gave_up)[0]

    # a requeued job (resume=auto) waits for the old process to exit, then continues its run
    requeued = start_train(*args, "train.steps=4000", "resume=auto", "lock_wait_s=300")
    _, first_err = first.communicate(timeout=300)
    assert first.returncode == 0, first_err[-3000:]
    requeued_out, requeued_err = requeued.communicate(timeout=300)
    assert requeued.returncode == 0, requeued_err[-3000:]
    assert "resuming from step 3000" in requeued_out

    with open(run_dir / "metrics.csv", newline="") as handle:
        rows = [(r["step"], r["kind"]) for r in csv.DictReader(handle) if r["kind"] != "vae"]
    assert len(rows) == len(set(rows))
    assert [step for step, kind in rows if kind == "eval"] == ["1000", "2000", "3000", "4000"]


@pytest.mark.slow
def test_a_stale_lock_of_a_killed_run_does_not_block(tmp_path, data_file):
    run_dir = tmp_path / "run"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}", "train.steps=120"]
    killed = start_train(*args)
    wait_for(lambda: holder(run_dir) and (run_dir / "checkpoints" / "step_000000000.pt").exists(), killed)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert f"pid {killed.pid} " in (run_dir / "run.lock").read_text()  # the file stays; its lock does not
    resumed = train(*args, "resume=auto", "lock_wait_s=0")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"pid {killed.pid} " not in (run_dir / "run.lock").read_text()


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs where this machine lets the tests mount one; else None (the seam is injected)."""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    mounted = (
        shutil.which("mount") is not None
        and subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount_point)], capture_output=True
        ).returncode
        == 0
    )
    yield mount_point if mounted else None
    if mounted:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


@pytest.mark.slow
def test_a_full_disk_is_one_line_that_names_the_file_and_what_was_kept(tmp_path, data_file, small_disk):
    env = None
    if small_disk is None:  # no tmpfs here: the checkpoint writes fail with ENOSPC from the fourth on
        env = {"OSCAR_TEST_ENOSPC_AFTER": "3"}
    run_dir = (small_disk or tmp_path) / "run"
    result = train(
        *TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}", "train.steps=100000",
        "checkpoint.every=30", "checkpoint.keep=1000", "eval.every=100000", env=env,
    )  # fmt: skip
    assert result.returncode == 74, result.stderr[-3000:]
    (line,) = error_lines(result)
    assert (
        line.startswith(f"error: cannot write {run_dir}/") and "no space left on the device (ENOSPC)" in line
    )
    kept = line.split("kept the last good checkpoint ")[1]
    name, metrics_step = kept.split(" and metrics.csv up to step ")
    checkpoints = run_dir / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir())[-1] == name  # no partial file left as a candidate
    assert torch.load(checkpoints / name, weights_only=True)["step"] == int(name[5:-3])
    with open(run_dir / "metrics.csv", newline="") as handle:
        steps = [int(r["step"]) for r in csv.DictReader(handle)]
    assert steps[-1] == int(metrics_step.replace(",", ""))


@pytest.mark.parametrize("mode", ["RUN", "MULTIRUN"])
def test_a_failed_job_writes_its_error_line_while_it_still_holds_the_run_dir(tmp_path, monkeypatch, mode):
    from hydra import compose, initialize_config_module
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from oscar_torchrl import run_files
    from oscar_torchrl.atomic import partial_writes
    from oscar_torchrl.train.cli.config_groups import register_configs
    from oscar_torchrl.train.cli.entry import run_from_hydra
    from oscar_torchrl.train.config import ConfigError
    from oscar_torchrl.train.run_dir import run_lock

    register_configs()
    job_dir = tmp_path / "job"
    with initialize_config_module("oscar_torchrl.train.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"hydra.run.dir={job_dir}"], return_hydra_config=True)
    cfg.hydra.runtime.output_dir = str(job_dir)
    cfg.hydra.mode = RunMode[mode]
    monkeypatch.setattr(HydraConfig.instance(), "cfg", HydraConfig.instance().cfg)  # restored afterwards
    HydraConfig.instance().set_config(cfg)

    def lock_is_held(run_dir) -> bool:
        took = run_lock.acquire(run_dir)  # False: this process holds it already
        if took:
            run_lock.release(run_dir)
        return not took

    # a run that fails once it holds the lock: a dir with checkpoints, and resume=false
    (job_dir / run_files.CHECKPOINTS).mkdir(parents=True)
    (job_dir / run_files.CHECKPOINTS / run_files.checkpoint_name(0)).write_bytes(b"")
    held_while_writing = []
    write_text = type(job_dir).write_text

    def spying_write_text(self, *args, **kwargs):
        if self in partial_writes(self.parent, run_files.ERROR):  # error.txt's temporary file
            held_while_writing.append(lock_is_held(self.parent))
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(type(job_dir), "write_text", spying_write_text)
    refusal = f"{job_dir} already holds checkpoints: pass resume=auto (or true) to continue it"
    if mode == "MULTIRUN":
        # a sweep job: the error line is written before the lock goes, so no other process sees the dir
        # between the failure and its record
        with pytest.raises(ConfigError):
            run_from_hydra(cfg)
        assert held_while_writing == [True]
        assert (job_dir / run_files.ERROR).read_text().startswith(refusal)
    else:
        with pytest.raises(SystemExit) as exited:
            run_from_hydra(cfg)
        assert exited.value.code == 2 and held_while_writing == []
        assert not (job_dir / run_files.ERROR).exists()
    assert not lock_is_held(job_dir)


@pytest.mark.slow
def test_resuming_an_oscar_run_from_a_checkpoint_without_a_vae_is_one_line_that_writes_nothing(
    tmp_path, data_file
):
    run_dir = tmp_path / "run"
    base = [*TINY, "train.steps=60", f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    assert train(*for_algo("sac-n", base), "algo=sac-n").returncode == 0
    (run_dir / "config.yaml").unlink()  # so that the config check cannot tell the runs apart
    before = (run_dir / "metrics.csv").read_bytes()
    resumed = train(*base, "algo=oscar", "resume=auto")
    assert resumed.returncode == 2 and "Traceback" not in resumed.stderr, resumed.stderr[-2000:]
    errors = [line for line in resumed.stderr.splitlines() if line.startswith("error: ")]
    assert (
        len(errors) == 1
        and "step_000000060.pt holds no vae, vae_config, ood_seed, which algo=oscar needs" in errors[0]
    )
    assert (run_dir / "metrics.csv").read_bytes() == before and not (run_dir / "config.yaml").exists()


@pytest.mark.slow
def test_a_checkpoint_of_another_loss_version_is_refused_in_one_line(tmp_path, data_file):
    """SAC-N's checkpoints from before the loss family hold OSCARLoss's buffer uniform_log_prob, which
    SACNLoss has not: resuming one is a line naming the step and the mismatch, not a traceback."""
    from oscar_torchrl import run_files

    run_dir = tmp_path / "run"
    base = [*for_algo("sac-n", TINY), "algo=sac-n", "train.steps=60", f"dataset.path={data_file}"]
    assert train(*base, f"hydra.run.dir={run_dir}").returncode == 0
    newest = sorted((run_dir / run_files.CHECKPOINTS).glob("step_*.pt"))[-1]
    payload = torch.load(newest, weights_only=True)
    payload["loss"]["uniform_log_prob"] = torch.tensor(-1.0)
    torch.save(payload, newest)
    before = (run_dir / run_files.METRICS).read_bytes()
    resumed = train(*base, "train.steps=120", "resume=auto", f"hydra.run.dir={run_dir}")
    assert resumed.returncode == 2 and "Traceback" not in resumed.stderr, resumed.stderr[-2000:]
    errors = [line for line in resumed.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, resumed.stderr[-2000:]
    assert (
        "the step-60 checkpoint does not fit this run's SACNLoss" in errors[0]
        and "uniform_log_prob" in errors[0]
    )
    assert (run_dir / run_files.METRICS).read_bytes() == before
