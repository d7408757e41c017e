"""Stop signals (SIGTERM, SIGUSR2, SIGINT, SIGHUP): a checkpoint at the interrupted step, exit code 75,
resume=auto ending exactly like an uninterrupted run, and submitit requeueing the job."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import ROOT, make_ted, run_report
from conftest import run_train as train

from oscar_torchrl import save_d4rl_hdf5
from oscar_torchrl.train.run_dir.preemption import EXIT_INTERRUPTED, StopSignals

TINY = [
    "env=hopper", "dataset=medium", "vae.steps=40", "train.steps=120", "eval.every=60", "eval.episodes=1",
    "train.log_every=40", "checkpoint.every=60", "train.actor_hidden=[32,32]", "train.critic_hidden=[32,32]",
    "loss.num_random=4", "train.batch_size=64", "num_threads=1", "progress=false",
]  # fmt: skip


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    return save_d4rl_hdf5(
        make_ted(n=400, obs_dim=11, act_dim=3, episode_len=100), tmp_path_factory.mktemp("d") / "h.hdf5"
    )


def rows(run_dir):
    """metrics.csv without the wall-clock speed column."""
    kept, lines = [], (run_dir / "metrics.csv").read_text().splitlines()
    speed = lines[0].split(",").index("steps_per_s")
    for line in lines:
        fields = line.split(",")
        fields[speed] = ""
        kept.append(tuple(fields))
    return kept


def summary(run_dir):
    return {k: v for k, v in json.loads((run_dir / "summary.json").read_text()).items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def straight(tmp_path_factory, data_file):
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    assert train(*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}").returncode == 0
    return run_dir


def check_interrupted(result, run_dir, step, signame="SIGTERM"):
    assert result.returncode == EXIT_INTERRUPTED, result.stderr[-3000:]
    assert "Traceback" not in result.stderr and "leaked semaphore" not in result.stderr, result.stderr[-3000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith("interrupted ")]
    assert len(lines) == 1, result.stderr[-3000:]
    where = f"at step {step:,}" if step is not None else "before the first checkpoint"
    assert lines[0].startswith(f"interrupted {where} by {signame}: "), lines[0]
    assert "resume with python train.py " in lines[0] and f"resume=auto hydra.run.dir={run_dir}" in lines[0]
    assert (run_dir / "interrupted.txt").read_text().strip() == lines[0]
    assert not (run_dir / "summary.json").exists()


@pytest.mark.parametrize(
    "point, step", [("vae_fit", None), ("ood_build", 0), ("eval", 60), ("train_step:75", 75)]
)
@pytest.mark.slow
def test_sigterm_in_any_phase_leaves_a_run_that_resume_auto_finishes_exactly(
    point, step, tmp_path, data_file, straight
):
    run_dir = tmp_path / "run"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    result = train(*args, env={"OSCAR_FAULT": point, "OSCAR_FAULT_SIGNAL": "SIGTERM"})
    check_interrupted(result, run_dir, step)
    checkpoints = (
        sorted(p.name for p in (run_dir / "checkpoints").glob("step_*.pt")) if step is not None else []
    )
    if step is not None:
        assert checkpoints[-1] == f"step_{step:09d}.pt"  # the interrupted step, not the last periodic one
        torch.load(run_dir / "checkpoints" / checkpoints[-1], weights_only=True)
    resumed = train(*args, "resume=auto")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert not (run_dir / "interrupted.txt").exists()
    assert rows(run_dir) == rows(straight)
    assert summary(run_dir) == summary(straight)


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
@pytest.mark.slow
def test_a_real_signal_mid_interval_then_resume_auto(signame, tmp_path, data_file, straight):
    """A scheduler's SIGTERM, or the SIGHUP of a closing terminal, from outside, between two log steps."""
    run_dir = tmp_path / "run"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    # the same run, given a longer budget so that the signal lands while it trains (train.steps may
    # change on resume; checkpoint.every=1000 leaves no periodic checkpoint before the signal)
    # as from a terminal: the test itself may run under nohup, whose ignored SIGHUP the child would inherit
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *args, "train.steps=2000", "checkpoint.every=1000"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.time() + 120
    metrics = run_dir / "metrics.csv"
    while time.time() < deadline and not (metrics.exists() and ",train," in metrics.read_text()):
        time.sleep(0.02)
    process.send_signal(getattr(signal, signame))
    _, stderr = process.communicate(timeout=120)
    result = subprocess.CompletedProcess(process.args, process.returncode, "", stderr)
    line = next(line for line in stderr.splitlines() if line.startswith("interrupted at step "))
    step = int(line.split()[3].replace(",", ""))
    # at or after the first log row (step 40): the signal may land between that row's write and the
    # step's read of the signal, which then stops the run at step 40 itself
    assert step >= 40, line
    check_interrupted(result, run_dir, step, signame)
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("step_*.pt")) == [
        "step_000000000.pt",
        f"step_{step:09d}.pt",
    ]
    # resume to a budget past the interrupted step (train.steps may change on resume): the rows of
    # the first 120 steps are the uninterrupted 120-step run's, the ones the checkpoint replays included
    resumed = train(*args, "resume=auto", f"train.steps={max(160, step + 40)}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]

    def first_120(run):
        return [r for r in rows(run)[1:] if int(r[0]) <= 120]

    assert first_120(run_dir) == first_120(straight)


@pytest.mark.slow
def test_resume_auto_starts_fresh_without_checkpoints_and_refuses_a_different_config(
    tmp_path, data_file, straight
):
    run_dir = tmp_path / "run"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    assert train(*args, "resume=auto").returncode == 0  # nothing there: an ordinary run
    assert summary(run_dir) == summary(straight)
    before = (run_dir / "summary.json").read_text()
    changed = train(*args, "resume=auto", "loss.beta=1")
    assert changed.returncode == 2 and "Traceback" not in changed.stderr
    assert f"error: {run_dir} holds a run with loss.beta=0.5, not 1.0" in changed.stderr
    assert (run_dir / "summary.json").read_text() == before
    again = train(*args, "resume=auto", "progress=true")  # not a result: continues (and is done)
    assert again.returncode == 0, again.stderr[-2000:]
    refused = train(*args)  # resume=false keeps its meaning
    assert refused.returncode == 2 and "already holds checkpoints" in refused.stderr
    # a longer resumed run that is interrupted no longer shows the shorter run's summary
    longer = train(
        *args,
        "resume=auto",
        "train.steps=200",
        env={"OSCAR_FAULT": "train_step:150", "OSCAR_FAULT_SIGNAL": "SIGTERM"},
    )
    assert longer.returncode == EXIT_INTERRUPTED, longer.stderr[-2000:]
    assert not (run_dir / "summary.json").exists() and (run_dir / "interrupted.txt").exists()


@pytest.mark.slow
def test_a_signal_at_the_last_step_lets_the_run_finish(tmp_path, data_file, straight):
    run_dir = tmp_path / "run"
    args = [*TINY, f"dataset.path={data_file}", f"hydra.run.dir={run_dir}"]
    result = train(*args, env={"OSCAR_FAULT": "train_step:120", "OSCAR_FAULT_SIGNAL": "SIGTERM"})
    assert result.returncode == 0, result.stderr[-2000:]
    assert summary(run_dir) == summary(straight) and not (run_dir / "interrupted.txt").exists()


@pytest.mark.slow
def test_a_second_signal_exits_at_once_and_leaves_nothing_broken(tmp_path, data_file):
    run_dir = tmp_path / "run"
    args = [
        *TINY,
        f"dataset.path={data_file}",
        f"hydra.run.dir={run_dir}",
        "train.steps=3000",
        "eval.every=3000",
    ]
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a suite started in the background of a non-interactive shell inherits SIGINT ignored, which
        # the run (rightly) keeps ignored: the child gets SIGINT's default, as a terminal's run has
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    metrics = run_dir / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and not (metrics.exists() and ",train," in metrics.read_text()):
        time.sleep(0.02)
    assert time.time() < deadline, "no training row in 120 s: the signals would land during start-up"
    process.send_signal(signal.SIGTERM)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == EXIT_INTERRUPTED
    # the second signal's exit, not the first's graceful stop, which exits 75 too (the kernel
    # may hand the two pending signals over in either order)
    assert "again: exiting at once" in stderr, stderr[-2000:]
    for checkpoint in (run_dir / "checkpoints").glob("step_*.pt"):
        torch.load(checkpoint, weights_only=True)
    resumed = train(*args, "resume=auto", "train.steps=200")
    assert resumed.returncode == 0, resumed.stderr[-3000:]


@pytest.mark.slow
def test_submitit_local_requeues_an_interrupted_job_which_resumes_and_finishes(tmp_path, data_file, straight):
    sweep_dir = tmp_path / "sweep"
    args = [
        *TINY,
        f"dataset.path={data_file}",
        "train.steps=1500",
        "checkpoint.every=1000",
        "eval.every=1000",
    ]
    process = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), "-m", "hydra/launcher=submitit_local", *args, "seed=0",
         f"hydra.sweep.dir={sweep_dir}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    metrics = sweep_dir / "0" / "metrics.csv"
    deadline = time.time() + 180
    while time.time() < deadline and not (metrics.exists() and ",train," in metrics.read_text()):
        time.sleep(0.05)
    # the job's own process (submitit's task), as Slurm would signal it before a time limit
    tasks = subprocess.run(
        ["pgrep", "-f", f"submitit.core._submit {sweep_dir}"], capture_output=True, text=True
    )
    pids = [int(p) for p in tasks.stdout.split()]
    assert len(pids) == 1, tasks
    os.kill(pids[0], signal.SIGUSR2)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr[-3000:]
    logs = "".join(p.read_text() for p in sweep_dir.glob(".submitit/*/*_log.*"))
    assert "interrupted at step " in logs and "by SIGUSR2: checkpoint written" in logs, logs[-3000:]
    assert "Requeued job" in logs
    job = sweep_dir / "0"
    assert len(list(sweep_dir.glob("*/summary.json"))) == 1 and not (job / "interrupted.txt").exists()
    keys = [(r[0], r[1]) for r in rows(job)[1:]]
    assert len(keys) == len(set(keys)), "duplicated metric rows"
    assert json.loads((job / "summary.json").read_text())["steps"] == 1500
    assert "resume=auto" in (job / ".hydra" / "overrides.yaml").read_text()


@pytest.mark.slow
def test_the_report_lists_interrupted_jobs_apart_from_failed_ones(tmp_path, data_file):
    sweep_dir = tmp_path / "sweep"
    result = train(
        "-m", *TINY, f"dataset.path={data_file}", "seed=0", f"hydra.sweep.dir={sweep_dir}",
        env={"OSCAR_FAULT": "train_step:75", "OSCAR_FAULT_SIGNAL": "SIGTERM"},
    )  # fmt: skip
    assert result.returncode == EXIT_INTERRUPTED
    report = run_report(sweep_dir)
    assert report.returncode == 0, report.stderr
    assert "interrupted jobs, not yet resumed" in report.stdout and "failed jobs:" not in report.stdout
    assert "INTERRUPTED" in report.stdout and "interrupted at step 75 by SIGTERM" in report.stdout
    # the job's next attempt fails: it is a failure now, no longer "not yet resumed"
    again = train(
        "-m",
        *TINY,
        f"dataset.path={data_file}",
        "seed=0",
        "loss.num_random=0",
        f"hydra.sweep.dir={sweep_dir}",
    )
    assert again.returncode != 0
    report = run_report(sweep_dir)
    assert "failed jobs:" in report.stdout and "interrupted jobs" not in report.stdout


def test_an_ignored_sighup_stays_ignored_as_under_nohup():
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with StopSignals() as stop:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) == stop._handle
            os.kill(os.getpid(), signal.SIGHUP)
            assert stop.signum is None
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)
