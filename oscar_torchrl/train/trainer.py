"""OSCAR's trainer: Algorithm 1 read top to bottom in :func:`run_checked`, one function per phase.

1. :func:`load_dataset`   D, in TorchRL's TED layout (optionally standardized).
2. :func:`fit_vae`        the state VAE (Alg. 1 lines 2-5).
3. :func:`build_ood`      D_ood, one perturbed state per dataset state (line 6), with
                          the paper's Table 2 statistics.
4. :func:`make_agent`     SAC with N critics and OSCARLoss, one Adam, SoftUpdate.
5. :func:`train`          the gradient steps (lines 7-12), evaluating every
                          ``eval.every`` steps and checkpointing every
                          ``checkpoint.every`` steps.

``algo=`` picks the algorithm (oscar_torchrl.train.algorithms): the baselines (cql,
sac-n, td3bc, iql) build their own loss and update step in phase 4 and skip
phases 2 and 3; the rest of the run is the same for all of them.

Checkpoints hold everything a resume needs (:class:`~oscar_torchrl.train.run_state.RunState`
owns the round trip), so a resumed run on CPU ends with the same metrics as an
uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from oscar_torchrl.atomic import WRITE_ERRORS, atomic_write_text
from oscar_torchrl.data import D4RLFormatError, JointBatchSource, make_dataset_buffer, make_ood_buffer
from oscar_torchrl.data.scores import normalize_return
from oscar_torchrl.data.sources import DatasetNotFound, OfflineDataset, resolve_dataset
from oscar_torchrl.envs import evaluate_policy, make_eval_env
from oscar_torchrl.manifold import StateVAE, fit_state_vae, perturb_states
from oscar_torchrl.train import run_files, run_lock
from oscar_torchrl.train.algorithms import Agent, get_algorithm
from oscar_torchrl.train.checkpoint import CheckpointDir, UnsafeCheckpoint
from oscar_torchrl.train.config import (
    ConfigError,
    check_against_data,
    check_config,
    check_resumable,
    lock_wait_seconds,
    resume_mode,
)
from oscar_torchrl.train.preemption import EXIT_INTERRUPTED, RunInterrupted, StopSignals
from oscar_torchrl.train.recording import MetricsRecorder, make_torchrl_logger
from oscar_torchrl.train.run_state import RunState

__all__ = [
    "run",
    "run_checked",
    "hydra_entry",
    "load_dataset",
    "fit_vae",
    "build_ood",
    "make_agent",
    "make_update_step",
    "train",
]

log = logging.getLogger("oscar_torchrl")

STATE_STD_EPS = 1e-3
#: the exit code of a run stopped by an output the OS would not write (sysexits' EX_IOERR)
EXIT_WRITE_FAILED = 74
USER_ERRORS = (ConfigError, D4RLFormatError, DatasetNotFound, UnsafeCheckpoint, run_lock.RunDirLocked)


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf."""


# ---- phase 1: D ---------------------------------------------------------------------------


def load_dataset(dataset: DictConfig, env_name: str, progress: bool = False) -> OfflineDataset:
    """D for ``env_name`` from the ``dataset`` node's source (a path, D4RL's cache or URL, Minari,
    or the bundled files), checked and optionally standardized."""
    resolved = resolve_dataset(
        env_name,
        dataset.name,
        source=dataset.source,
        path=dataset.path,
        minari_id=dataset.minari_id,
        d4rl_url=dataset.d4rl_url,
        progress=progress,
    )
    data = resolved.data
    action = data.get("action")
    if action.abs().max() > 1 + 1e-3:
        raise ConfigError(
            f"{resolved.description}: actions must lie in [-1, 1], found values up to {action.abs().max():.4g}"
        )
    data.set("action", action.clamp(-1, 1))
    mean = std = None
    if dataset.normalize_states:
        mean = data.get("observation").mean(0)
        std = data.get("observation").std(0) + STATE_STD_EPS
        for key in ("observation", ("next", "observation")):
            data.set(key, (data.get(key) - mean) / std)
    log.info("dataset: %s", resolved.description)
    log.info(
        "states: %s; scores normalized with %s's references (%g, %g)",
        "standardized with the dataset's mean and std, eps 1e-3 (alpha is in standardized units)"
        if mean is not None
        else "raw",
        resolved.score_reference,
        resolved.ref_min_score,
        resolved.ref_max_score,
    )
    return dataclasses.replace(resolved, data=data, state_mean=mean, state_std=std)


# ---- phase 2: the VAE (Alg. 1, lines 2-5) ----------------------------------------------------


def fit_vae(
    vae_cfg: DictConfig,
    states: torch.Tensor,
    recorder: MetricsRecorder,
    device,
    *,
    seed: int,
    progress: bool,
    stop: StopSignals | None = None,
) -> StateVAE:
    """The state VAE, fitted with the ``vae`` node's sizes; its losses recorded 20 times."""
    bar = tqdm(total=vae_cfg.steps, desc="VAE", disable=not progress, dynamic_ncols=True)
    every = max(1, vae_cfg.steps // 20)

    def callback(step: int, losses: dict) -> None:
        bar.update(1)
        if stop is not None:
            stop.check(None)  # nothing to checkpoint yet: the fit is lost, a resume starts again
        if step % every == 0 or step == vae_cfg.steps:
            bar.set_postfix(loss=f"{losses['loss']:.4g}")
            recorder.record(step, "vae", {f"vae_{k}": v for k, v in losses.items()})

    vae = fit_state_vae(
        states,
        steps=vae_cfg.steps,
        batch_size=vae_cfg.batch_size,
        lr=vae_cfg.lr,
        seed=seed,
        device=device,
        callback=callback,
        latent_dim=vae_cfg.latent_dim,
        hidden=list(vae_cfg.hidden),
    )
    bar.close()
    return vae


# ---- phase 3: D_ood (Alg. 1, line 6) ------------------------------------------------------------


def build_ood(
    ood_cfg: DictConfig,
    states: torch.Tensor,
    vae: StateVAE,
    ood_seed: int,
    device,
    *,
    batch_size: int,
    compile: bool = False,
):
    """D_ood at the ``ood`` node's alpha, drawn from ``ood_seed``, and the paper's Table 2 statistics
    (l2 distance; VAE reconstruction error of D and D_ood)."""
    generator = torch.Generator(device=device).manual_seed(ood_seed)
    ood_states = perturb_states(
        vae, states, ood_cfg.alpha, generator=generator, chunk_size=ood_cfg.chunk_size, compile=compile
    )
    d_ood = make_ood_buffer(ood_states, batch_size, device=device)
    distance = (ood_states - states).norm(dim=-1)

    def mean_reconstruction_error(x: torch.Tensor) -> float:
        with torch.no_grad():
            return torch.cat([(c - vae(c)).pow(2).sum(-1) for c in x.split(ood_cfg.chunk_size)]).mean().item()

    stats = {
        "min": distance.min().item(),
        "mean": distance.mean().item(),
        "median": distance.median().item(),
        "max": distance.max().item(),
        "recon_error_data": mean_reconstruction_error(states),
        "recon_error_ood": mean_reconstruction_error(ood_states),
    }
    log.info(
        "D_ood: %d states at l2 distance min %.6g / mean %.6g / median %.6g / max %.6g; "
        "VAE reconstruction error D %.4g vs D_ood %.4g",
        len(d_ood),
        stats["min"],
        stats["mean"],
        stats["median"],
        stats["max"],
        stats["recon_error_data"],
        stats["recon_error_ood"],
    )
    return d_ood, stats


# ---- phase 4: the agent --------------------------------------------------------------------------


def make_agent(cfg: DictConfig, obs_dim: int, action_spec, device) -> Agent:
    """``algo``'s loss (OSCARLoss for OSCAR: SAC with N critics), one Adam, SoftUpdate."""
    return get_algorithm(cfg.algo.name).make_agent(cfg, obs_dim, action_spec, device)


def make_update_step(agent: Agent, cfg: DictConfig):
    """One gradient step, ``update(batch, step)``: the loss forward and backward, Adam and the target update.

    ``compile`` wraps the loss in torch.compile; ``cudagraphs`` captures OSCAR's
    step in a CUDA graph (tensordict's CudaGraphModule, CUDA only), which removes
    the per-kernel launch cost that dominates a step of this size on a GPU.
    ``train.precision=bf16`` runs the loss forward under bfloat16 autocast (matmuls
    in bf16 with fp32 accumulation; on CPUs with AMX about 3x faster): an opt-in
    that departs from the paper's fp32 numerics.
    """
    return get_algorithm(cfg.algo.name).make_update_step(agent, cfg)


# ---- phase 5: training (Alg. 1, lines 7-12) with evaluation and checkpoints ---------------------


def train(
    cfg: DictConfig,
    agent: Agent,
    batches: JointBatchSource,
    env,
    recorder: MetricsRecorder,
    checkpoints: CheckpointDir,
    state: RunState,
    stop: StopSignals,
) -> RunState:
    """Runs the gradient steps from ``state.step`` to ``train.steps``; returns the final state.

    A stop signal ends the step (and the evaluation) in progress, then writes a
    checkpoint at that step and raises RunInterrupted.
    """
    algorithm = get_algorithm(cfg.algo.name)
    update = make_update_step(agent, cfg)
    knobs = algorithm.summary_hyperparameters(cfg)
    hyperparameters = {name: knobs[name] for name in ("ood_alpha", "beta") if knobs[name] is not None}
    bar = tqdm(
        total=cfg.train.steps,
        initial=state.step,
        desc=algorithm.name,
        disable=not cfg.progress,
        dynamic_ncols=True,
    )
    interval_start, interval_steps = time.perf_counter(), 0
    if state.step == cfg.train.steps == 0:
        evaluate(cfg, agent, env, recorder, state)
    while state.step < cfg.train.steps:
        step = state.step + 1
        batch = batches.sample()
        out = update(batch, step)
        batches.update_priority(batch)  # the loss wrote the batch's TD errors (prioritized sampler)
        for key in algorithm.train_metrics:
            if key in out.keys():
                state.sums[key] = state.sums.get(key, 0.0) + out[key]
                state.counts[key] = state.counts.get(key, 0) + 1
        interval_steps += 1
        bar.update(1)
        if step % cfg.train.log_every == 0 or step == cfg.train.steps:
            # a delayed term (TD3+BC's actor) is averaged over the steps that computed it
            means = {key: float(value) / state.counts[key] for key, value in state.sums.items()}
            bad = [key for key in algorithm.loss_keys if not math.isfinite(means.get(key, 0.0))]
            if bad:
                diagnostics = recorder.path.parent / "diverged.json"
                diagnostics.write_text(json.dumps({"step": step, "means_since_last_log": means}, indent=2))
                raise TrainingDiverged(
                    f"{bad[0]} became {means[bad[0]]} between steps {state.last_log_step + 1} and {step}; "
                    f"stopped (diagnostics in {diagnostics}; the last good checkpoint is kept)"
                )
            elapsed = time.perf_counter() - interval_start
            means.update(hyperparameters, steps_per_s=interval_steps / max(elapsed, 1e-9))
            recorder.record(step, "train", means)
            state.sums.clear()
            state.counts.clear()
            state.last_log_step = step
            interval_start, interval_steps = time.perf_counter(), 0
        state.step = step
        if step % cfg.eval.every == 0 or step == cfg.train.steps:
            evaluate(cfg, agent, env, recorder, state)
            bar.set_postfix(score=f"{state.last_score:.1f}")
        signum = stop.signum  # read once: a signal from here on waits for the next step
        if step % cfg.checkpoint.every == 0 or step == cfg.train.steps or signum is not None:
            save_checkpoint(checkpoints, agent, state, batches)
        if signum is not None and step < cfg.train.steps:  # at the last step the run just finishes
            raise RunInterrupted(signum, step)
    bar.close()
    return state


def evaluate(cfg: DictConfig, agent: Agent, env, recorder: MetricsRecorder, state: RunState) -> None:
    returns = torch.tensor(
        evaluate_policy(
            agent.policy,
            env,
            cfg.eval.episodes,
            max_steps=cfg.env.max_episode_steps,
            seed=cfg.seed + state.step,
        )
    )
    mean = returns.mean().item()
    score = normalize_return(mean, *state.ref_scores)
    std = returns.std().item() if returns.numel() > 1 else 0.0
    recorder.record(state.step, "eval", {"return": mean, "return_std": std, "normalized_score": score})
    state.record_evaluation(mean, score)
    tqdm.write(
        f"[eval] step {state.step:,}: return {mean:.1f} ± {std:.1f} over {returns.numel()} episodes, "
        f"normalized score {score:.1f} (best {state.best_score:.1f})",
        file=sys.stderr,
    )


def save_checkpoint(
    checkpoints: CheckpointDir, agent: Agent, state: RunState, batches: JointBatchSource
) -> None:
    """Writes a checkpoint, unless a parameter is NaN or inf: a non-finite one never replaces a good one."""
    for name, tensor in agent.loss.state_dict().items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise TrainingDiverged(
                f"{name} is NaN or inf at step {state.step}; stopped, the last good checkpoint is kept"
            )
    checkpoints.save(state.checkpoint(agent, batches), state.step)


# ---- the run -------------------------------------------------------------------------------------


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name} but CUDA is not available")
    return torch.device(name)


def check_inputs(cfg: DictConfig, run_dir: Path) -> None:
    """The checks that need neither the dataset nor the run dir's lock: the config, the dir, the env
    (before the lock, so that a bad override is reported at once, not after a lock wait)."""
    check_config(cfg)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"output dir {run_dir} cannot be written: {err.strerror or err}") from None
    try:
        OmegaConf.to_container(cfg.env, resolve=True)  # gym_id: the registry's unless overridden
    except Exception as err:  # noqa: BLE001 - omegaconf wraps the resolver's KeyError
        raise ConfigError(f"env.name={cfg.env.name!r}: {str(err).splitlines()[0]}") from None


def set_up_device(cfg: DictConfig) -> torch.device:
    device = resolve_device(cfg.device)
    if cfg.cudagraphs and device.type != "cuda":
        raise ConfigError(f"cudagraphs=true needs a CUDA device, got device={cfg.device} ({device})")
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    return device


def open_checkpoints(cfg: DictConfig, run_dir: Path, device) -> tuple[CheckpointDir, dict | None]:
    """The run dir's checkpoints, and the newest good one's payload under ``resume`` (None: start)."""
    checkpoints = CheckpointDir(run_dir / "checkpoints", keep=cfg.checkpoint.keep)
    mode = resume_mode(cfg)
    if checkpoints.paths() and mode == "false":
        raise ConfigError(
            f"{run_dir} already holds checkpoints: pass resume=auto (or true) to continue it, "
            f"or choose another hydra.run.dir"
        )
    if checkpoints.paths() and (run_dir / run_files.CONFIG).exists():
        check_resumable(OmegaConf.load(run_dir / run_files.CONFIG), cfg, run_dir)
    checkpoints.remove_partial_writes()
    if mode == "false":
        return checkpoints, None
    resumed = checkpoints.load_latest(map_location=device)
    if resumed is None:
        log.info(
            "resume=%s: %s holds no usable checkpoint, starting from the beginning",
            mode,
            checkpoints.directory,
        )
    else:
        log.info("resuming from step %d (%s)", resumed["step"], checkpoints.path(resumed["step"]).name)
    return checkpoints, resumed


def make_checked_eval_env(cfg: DictConfig, dataset: OfflineDataset):
    """The evaluation env, refused if its state or action size is not the dataset's."""
    states, actions = dataset.data.get("observation"), dataset.data.get("action")
    env = make_eval_env(cfg.env.gym_id, state_mean=dataset.state_mean, state_std=dataset.state_std)
    env_obs_dim, env_act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    if (env_obs_dim, env_act_dim) != (states.shape[-1], actions.shape[-1]):
        raise ConfigError(
            f"{dataset.description}: states of dim {states.shape[-1]} and actions of dim {actions.shape[-1]} "
            f"do not match {cfg.env.gym_id} ({env_obs_dim} and {env_act_dim})"
        )
    return env


def open_outputs(cfg: DictConfig, run_dir: Path, resumed: dict | None) -> MetricsRecorder:
    """Every input is checked: the resolved config, and metrics.csv cut back to the checkpoint resumed."""
    logger = make_torchrl_logger(cfg.logger, run_dir, f"{cfg.algo.name}-{cfg.env.name}-{cfg.dataset.name}")
    (run_dir / run_files.CONFIG).write_text(OmegaConf.to_yaml(cfg, resolve=True))
    # an earlier attempt's outcome no longer holds: this attempt writes its own
    for name in (run_files.INTERRUPTED, run_files.ERROR, run_files.SUMMARY):
        (run_dir / name).unlink(missing_ok=True)
    recorder = MetricsRecorder(run_dir / run_files.METRICS, logger)
    if resumed is not None:
        recorder.truncate_after(resumed["step"])
    else:
        recorder.clear()  # rows of an attempt killed before its first checkpoint
    return recorder


def run(cfg: DictConfig, run_dir: str | os.PathLike, stop: StopSignals | None = None) -> dict:
    """Algorithm 1, top to bottom. Returns the summary that is also written to summary.json.

    ``stop`` (entered by :func:`hydra_entry`) turns SIGTERM, SIGUSR2, SIGINT and SIGHUP into a
    checkpoint at the next safe point and :class:`~oscar_torchrl.train.preemption.RunInterrupted`.
    """
    run_dir = Path(run_dir)
    check_inputs(cfg, run_dir)
    with run_lock.holding(run_dir, lock_wait_seconds(cfg)):  # before the run writes anything
        return run_checked(cfg, run_dir, stop)


def run_checked(cfg: DictConfig, run_dir: Path, stop: StopSignals | None = None) -> dict:
    """:func:`run` once :func:`check_inputs` has passed and the run dir's lock is held."""
    start_time = time.time()
    stop = stop if stop is not None else StopSignals()  # not entered: never requested
    device = set_up_device(cfg)
    checkpoints, resumed = open_checkpoints(cfg, run_dir, device)
    algorithm = get_algorithm(cfg.algo.name)
    if resumed is not None and algorithm.uses_ood_states and resumed.get("vae") is None:
        raise UnsafeCheckpoint(
            f"{checkpoints.path(resumed['step'])} holds no VAE, which algo={algorithm.name} needs: it is "
            f"not a checkpoint of this run; move it away, or choose another hydra.run.dir"
        )

    # 1. D
    dataset = load_dataset(cfg.dataset, cfg.env.name, cfg.progress)
    states = dataset.data.get("observation")
    env = make_checked_eval_env(cfg, dataset)
    check_against_data(cfg, states.shape[-1], states.shape[0])
    recorder = open_outputs(cfg, run_dir, resumed)
    note = algorithm.prepare_dataset(cfg, dataset.data)  # on the training copy only: evaluation stays raw
    if note:
        log.info(note)
    torch.manual_seed(cfg.seed)
    state = RunState.start(
        (dataset.ref_min_score, dataset.ref_max_score), start_time, cfg.seed + 10_007, resumed, device
    )

    ood_stats, d_ood = None, None
    if algorithm.uses_ood_states:
        # 2. the VAE (a resumed run's comes from its checkpoint)
        if state.vae is None:
            state.vae = fit_vae(
                cfg.vae, states, recorder, device, seed=cfg.seed, progress=cfg.progress, stop=stop
            )
        # 3. D_ood, rebuilt bit for bit from its seed on resume
        d_ood, ood_stats = build_ood(
            cfg.ood,
            states.to(device),
            state.vae,
            state.ood_seed,
            device,
            batch_size=cfg.train.batch_size,
            compile=cfg.compile,
        )
    batches = JointBatchSource(
        make_dataset_buffer(
            dataset.data,
            cfg.train.batch_size,
            device=device,
            sampler=cfg.train.sampler,
            priority_alpha=cfg.train.priority_alpha,
            priority_beta=cfg.train.priority_beta,
        ),
        d_ood,
        pairing=cfg.ood.pairing,
    )

    # 4. the agent
    agent = make_agent(cfg, states.shape[-1], env.action_spec.to(device), device)
    if resumed is not None:
        state.restore(agent, batches, resumed)
    else:
        save_checkpoint(checkpoints, agent, state, batches)
    stop.check(state.step)  # a signal while D_ood was built: the step-0 checkpoint holds the VAE

    # 5. training, with evaluation and checkpoints
    state = train(cfg, agent, batches, env, recorder, checkpoints, state, stop)
    env.close()
    return write_summary(cfg, run_dir, algorithm, dataset, state, ood_stats, device)


def write_summary(
    cfg: DictConfig, run_dir: Path, algorithm, dataset, state: RunState, ood_stats, device
) -> dict:
    """summary.json: the last and best scores, D_ood's Table 2 statistics and the knobs that set them."""
    summary = {
        "algo": algorithm.name,
        "final_return": state.last_return,
        "final_normalized_score": state.last_score,
        "best_normalized_score": state.best_score,
        "steps": state.step,
        "ood_distance": {key: ood_stats[key] for key in ("min", "mean", "median", "max")}
        if ood_stats
        else None,
        "ood_reconstruction_error": (
            {"data": ood_stats["recon_error_data"], "ood": ood_stats["recon_error_ood"]}
            if ood_stats
            else None
        ),
        "dataset": dataset.description,
        "normalize_states": bool(cfg.dataset.normalize_states),
        "sampler": cfg.train.sampler,
        **algorithm.summary_hyperparameters(cfg),
        "seed": cfg.seed,
        "wall_time_s": state.wall_time(),
    }
    if device.type == "cuda":
        summary["peak_gpu_memory_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    atomic_write_text(run_dir / run_files.SUMMARY, json.dumps(summary, indent=2))
    log.info(
        "done: final normalized score %.1f (best %.1f)",
        summary["final_normalized_score"],
        summary["best_normalized_score"],
    )
    return summary


def resume_command(run_dir: Path, overrides: list[str]) -> str:
    """The command line that continues ``run_dir``: the same program and overrides, resume=auto."""
    kept = [o for o in overrides if not o.startswith(("resume=", "hydra.run.dir="))]
    program = "python train.py" if Path(sys.argv[0]).name == "train.py" else "oscar-train"
    return " ".join([program, *kept, "resume=auto", f"hydra.run.dir={run_dir}"])


def kept_outputs(run_dir: Path) -> str:
    """What a run that stops on a write error leaves to resume from: its newest checkpoint and metrics."""
    paths = CheckpointDir(run_dir / "checkpoints").paths()
    kept = [f"the last good checkpoint {paths[-1].name}" if paths else "no checkpoint"]
    metrics = run_dir / run_files.METRICS
    rows = metrics.read_text().splitlines()[1:] if metrics.exists() else []
    steps = [row.split(",", 2)[0] for row in rows if row.split(",", 2)[1] in ("train", "eval")]
    kept.append(
        f"{run_files.METRICS} up to step {int(steps[-1]):,}"
        if steps
        else f"no training rows in {run_files.METRICS}"
    )
    return " and ".join(kept)


def write_error_message(err: OSError, run_dir: Path) -> str:
    name = errno.errorcode.get(err.errno, str(err.errno))
    return f"cannot write {err.filename}: {WRITE_ERRORS[err.errno]} ({name}); kept {kept_outputs(run_dir)}"


def hydra_entry(cfg: DictConfig) -> float:
    """train.py's body: runs in Hydra's output dir and turns user errors into one line.

    Exit codes: 0 done, 2 a user error (or a divergence, or a run dir another process
    holds), 74 an output the OS would not write (a full disk, a quota, a read-only or
    forbidden dir: the line names the file and what was kept), 75 interrupted by a stop
    signal (resumable: the line printed says how; under submitit, whose SIGUSR2 handler
    requeues the job, submitit's own code), anything else a bug.
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    # a log line that cannot be written (a full disk) must not print a traceback of its own
    logging.raiseExceptions = False
    # the lock is held until this attempt's outcome (interrupted.txt, error.txt) is written
    with StopSignals() as stop, contextlib.ExitStack() as lock:
        try:
            check_inputs(cfg, run_dir)
            lock.enter_context(run_lock.holding(run_dir, lock_wait_seconds(cfg)))
            return run_checked(cfg, run_dir, stop)["final_normalized_score"]
        except RunInterrupted as err:
            message = f"{err}, resume with {resume_command(run_dir, list(hydra_cfg.overrides.task))}"
            atomic_write_text(run_dir / run_files.INTERRUPTED, message + "\n")  # the sweep report reads it
            print(message, file=sys.stderr, flush=True)
            stop.hand_on(err.signum)  # submitit's handler requeues the job from here
            sys.exit(EXIT_INTERRUPTED)
        except Exception as err:
            write_error = isinstance(err, OSError) and err.errno in WRITE_ERRORS
            user_error = isinstance(err, USER_ERRORS + (TrainingDiverged,))
            if write_error:
                message = write_error_message(err, run_dir)
            elif user_error:
                message = str(err).splitlines()[0]
            else:
                message = f"{type(err).__name__}: {err}".splitlines()[0]
            if multirun:
                # the other jobs go on; the sweep report reads this line (not in a dir another process holds)
                if not isinstance(err, run_lock.RunDirLocked):
                    # under the lock (already held, or taken now if free): never in a dir another holds
                    with contextlib.suppress(OSError, run_lock.RunDirLocked), run_lock.holding(run_dir):
                        (run_dir / run_files.ERROR).write_text(message + "\n")
                        (run_dir / run_files.INTERRUPTED).unlink(missing_ok=True)
                raise
            if not (user_error or write_error):
                raise
            print(f"error: {message}", file=sys.stderr)
            sys.exit(EXIT_WRITE_FAILED if write_error else 2)
