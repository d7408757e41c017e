"""The conservative term's push on V, with paired against independent OOD draws (RESULTS.md's figure).

    python benchmarks/conservative_push.py <run dir> [<run dir> ...] [--batches 16] [--probes 512]
        [--csv FILE] [--plot FILE --metrics-from <run dir> ... --curve-task TASK]
    python benchmarks/conservative_push.py --from-csv FILE --plot FILE --metrics-from ...   # no checkpoints

For each checkpoint of each OSCAR run it takes the critics as they were, draws
``--batches`` batches of D, and gives each batch its OOD states twice: paired (the
perturbations of the batch's own states) and independent (of another draw of D's
states, Algorithm 1's lines 8-9). For each batch it takes g, the gradient of the
conservative term (beta times Eq. 8) with respect to the critics' parameters, and the
change that one gradient step along -g makes to V(s) = mean_k Q_k(s, pi(s)) (the
policy's mode) at ``--probes`` fixed dataset states: push(s) = -dV(s)/dtheta . g, per
unit step size. It writes, per checkpoint and pairing,

- ``push_mean``: the mean of push(s) over batches and states (how far V moves overall);
- ``push_noise``: the std of push(s) over the batches, averaged over the states (how much
  one batch's push on a state's V differs from another's: the noise that TD bootstraps);
- ``td_push_noise``: the same for the TD term's gradient (Eq. 3), for scale.

The step is plain gradient descent, not Adam's, so the numbers compare the two draws
with each other, not with a training step's size.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oscar_torchrl import run_files
from oscar_torchrl.data.buffers import OOD_KEY, TED_KEYS
from oscar_torchrl.envs import make_env
from oscar_torchrl.manifold import perturb_states
from oscar_torchrl.train.algorithm1.phases import load_dataset
from oscar_torchrl.train.algorithms import make_algorithm
from oscar_torchrl.train.algorithms.oscar import vae_from_checkpoint
from oscar_torchrl.train.run_dir.checkpoint import Checkpoint, CheckpointDir, load_checkpoint
from oscar_torchrl.train.run_dir.saved_config import read_run_config

FIELDS = (
    "task",
    "beta",
    "train_pairing",
    "seed",
    "step",
    "pairing",
    "push_mean",
    "push_noise",
    "td_push_noise",
)


def _directional_change(value_fn, params: list[torch.Tensor], direction: list[torch.Tensor]) -> torch.Tensor:
    """dV/dtheta . direction for every entry of V = value_fn(), by the double-backward trick."""
    value = value_fn()
    u = torch.zeros_like(value, requires_grad=True)
    grads = torch.autograd.grad((value * u).sum(), params, create_graph=True)
    dot = sum((g * d).sum() for g, d in zip(grads, direction))
    return torch.autograd.grad(dot, u)[0]


def run_pushes(run_dir: Path, *, batches: int = 16, probes: int = 512, seed: int = 0) -> list[dict]:
    cfg = read_run_config(run_dir / run_files.CONFIG)
    if cfg.algo.name != "oscar":
        print(
            f"{run_dir}: skipped, it ran algo={cfg.algo.name} (the push is measured on OSCAR runs)",
            file=sys.stderr,
        )
        return []
    data = load_dataset(cfg.dataset, cfg.env.name, cfg.progress).data.select(*TED_KEYS)
    states = data.get("observation")
    env = make_env(cfg.env.gym_id)
    agent = make_algorithm(cfg).make_agent(states.shape[-1], env.action_spec, torch.device("cpu"))
    env.close()
    loss = agent.loss
    params = list(loss.qvalue_network_params.values(True, True))
    g = torch.Generator().manual_seed(seed)
    probe = TensorDict(
        {"observation": states[torch.randperm(states.shape[0], generator=g)[:probes]]}, [probes]
    )
    rows = []
    for path in CheckpointDir(run_dir / run_files.CHECKPOINTS).paths():
        checkpoint = Checkpoint.from_payload(load_checkpoint(path, map_location="cpu"))
        if checkpoint.step == 0:
            continue
        loss.load_state_dict(checkpoint.loss)
        vae = vae_from_checkpoint(checkpoint.algorithm_state, "cpu")
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            probe_action = loss.actor_network(probe.clone()).get("action")

        def value(action=probe_action):
            return loss.critic_values(probe, action).mean(0)

        draws = torch.Generator().manual_seed(seed + 1)
        pushes = {"paired": [], "independent": []}
        td_pushes = []
        for _ in range(batches):
            index = torch.randint(states.shape[0], (cfg.train.batch_size,), generator=draws)
            other = torch.randint(states.shape[0], (cfg.train.batch_size,), generator=draws)
            batch = data[index].clone()
            td_loss, _ = loss.qvalue_loss(batch)
            grad = torch.autograd.grad(td_loss, params)
            td_pushes.append(-_directional_change(value, params, grad).detach())
            for pairing, source in (("paired", index), ("independent", other)):
                ood = perturb_states(
                    vae, states[source], cfg.ood.alpha, generator=draws, direction=cfg.ood.direction
                )
                batch.set(OOD_KEY, ood)
                conservative, _ = loss.conservative_loss(batch)
                grad = torch.autograd.grad(conservative, params)
                pushes[pairing].append(-_directional_change(value, params, grad).detach())
        td_noise = torch.stack(td_pushes).std(0).mean().item()
        for pairing, values in pushes.items():
            stacked = torch.stack(values)  # (batches, probes)
            rows.append(
                {
                    "task": f"{cfg.env.name}-{cfg.dataset.name}",
                    "beta": float(cfg.loss.beta),
                    "train_pairing": cfg.ood.get("pairing", "independent"),
                    "seed": cfg.seed,
                    "step": checkpoint.step,
                    "pairing": pairing,
                    "push_mean": stacked.mean().item(),
                    "push_noise": stacked.std(0).mean().item(),
                    "td_push_noise": td_noise,
                }
            )
    return rows


def plot(rows: list[dict], curves: dict[tuple, list[list[dict]]], curve_task: str, out: Path) -> None:
    """Left: the conservative push's noise on V relative to the TD push's, for paired and independent
    draws on the same critics, per task and beta (mean over the runs and their pairings). Right:
    q_data and q_conservative over training on ``curve_task``, mean over the seeds of each (pairing, beta)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 6.2))
    groups = sorted({(r["task"], r["beta"]) for r in rows})
    colours = dict(zip(groups, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for group in groups:
        for pairing, style in (("independent", "-"), ("paired", "--")):
            picked = [r for r in rows if (r["task"], r["beta"]) == group and r["pairing"] == pairing]
            steps = sorted({r["step"] for r in picked})
            ratio = []
            for step in steps:
                at = [r["push_noise"] / r["td_push_noise"] for r in picked if r["step"] == step]
                ratio.append(sum(at) / len(at))
            left.plot(steps, ratio, style, marker=".", color=colours[group],
                      label=f"{group[0]}, beta={group[1]:g}: {pairing} draw")  # fmt: skip
    left.set_yscale("log")
    left.set_xlabel("gradient step of the checkpoint")
    left.set_ylabel("batch-to-batch std of beta * Eq. 8's push on V(s)\n/ that of the TD term's push")
    left.set_title(
        "noise of the conservative push: independent (solid) vs paired (dashed) OOD states", fontsize="medium"
    )
    left.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    for (pairing, beta), runs in sorted(curves.items()):
        style = "--" if pairing == "paired" else "-"
        steps = [int(r["step"]) for r in runs[0]]
        for key, colour in (
            ("q_data", "C0" if beta < 1 else "C2"),
            ("q_conservative", "C3" if beta < 1 else "C1"),
        ):
            mean = [sum(float(run[i][key]) for run in runs) / len(runs) for i in range(len(steps))]
            right.plot(
                steps, mean, style, color=colour, label=f"{key}, {pairing}, beta={beta:g} ({len(runs)} seeds)"
            )
    right.set_xlabel("gradient step")
    right.set_ylabel("Q (mean over the log interval and the seeds)")
    right.set_title(
        f"{curve_task}: Q on D's pairs (q_data) and at D_ood with the policy's actions (q_conservative)",
        fontsize="medium",
    )
    right.legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def train_rows(run_dir: Path) -> list[dict]:
    return run_files.read_metrics(run_dir / run_files.METRICS, kinds=(run_files.TRAIN,))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", type=Path, help="OSCAR run dirs with their checkpoints")
    parser.add_argument(
        "--from-csv",
        type=Path,
        default=None,
        help="read the rows of an earlier --csv instead (no checkpoints needed)",
    )
    parser.add_argument("--batches", type=int, default=16)
    parser.add_argument("--probes", type=int, default=512)
    parser.add_argument("--csv", type=Path, default=None, help="write the rows here")
    parser.add_argument(
        "--metrics-from",
        type=Path,
        nargs="*",
        default=[],
        help="OSCAR run dirs whose metrics.csv the right panel draws",
    )
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument("--curve-task", default="halfcheetah-medium-replay", help="the right panel's task")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    if args.from_csv:
        with args.from_csv.open(newline="") as handle:
            rows = [
                {k: (v if k in ("task", "train_pairing", "pairing") else float(v)) for k, v in r.items()}
                for r in csv.DictReader(handle)
            ]
    for run_dir in args.runs:
        pushes = run_pushes(run_dir, batches=args.batches, probes=args.probes)
        rows += pushes
        for row in pushes[-2:]:
            print(
                ", ".join(
                    f"{k}={row[k]:.4g}" if isinstance(row[k], float) else f"{k}={row[k]}" for k in FIELDS
                )
            )
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, FIELDS)
            writer.writeheader()
            writer.writerows(rows)
    if args.plot:
        curves: dict[tuple[str, float], list[list[dict]]] = {}
        for run_dir in args.metrics_from:
            cfg = read_run_config(run_dir / run_files.CONFIG)
            if cfg.algo.name == "oscar" and f"{cfg.env.name}-{cfg.dataset.name}" == args.curve_task:
                key = (cfg.ood.get("pairing", "independent"), float(cfg.loss.beta))
                curves.setdefault(key, []).append(train_rows(run_dir))
        plot(rows, curves, args.curve_task, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
