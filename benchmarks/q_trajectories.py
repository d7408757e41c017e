"""Q on the data over training, per group of runs (RESULTS.md's "Is it the data?", "The long run").

    python benchmarks/q_trajectories.py <sweep dir> [<sweep dir> ...] [--steps 2000,10000,20000]
        [--data-return] [--plot FILE]

Groups the finished jobs as the sweep report does (task, algorithm and swept keys) and prints,
per group, the mean over seeds of metrics.csv's ``q_data`` (mean Q on the dataset's pairs) at
the train rows nearest ``--steps``, with the VAE's reconstruction error of D and D_ood from
summary.json where the run built D_ood. ``--data-return`` adds the data's discounted return:
the mean over D of each pair's discounted return to its episode's end at the run's gamma
(oscar_torchrl.data.episodes.discounted_returns), the behaviour policy's value that q_data
over- or under-estimates; it loads each run's dataset as its config names it. ``--plot``
draws q_data against the step, a panel per task and a line per group, with the data's
discounted return as a dashed line. Reads run dirs (oscar_torchrl.run_files names
their files) and, for ``--data-return``, their datasets.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from oscar_torchrl import run_files
from oscar_torchrl.data.episodes import discounted_returns
from oscar_torchrl.report.runs import collect_jobs, group_jobs
from oscar_torchrl.train.algorithm1.phases import load_dataset
from oscar_torchrl.train.algorithms import make_algorithm


def q_curve(job) -> dict[int, float]:
    rows = run_files.read_metrics(job.directory / run_files.METRICS, kinds=(run_files.TRAIN,))
    return {int(r["step"]): float(r["q_data"]) for r in rows if r.get("q_data")}


def nearest(curve: dict[int, float], step: int) -> float:
    if not curve:
        return math.nan
    return curve[min(curve, key=lambda s: abs(s - step))]


def data_return(job, cache: dict) -> float:
    """The mean over the job's D of the discounted return to each episode's end, at its gamma, in
    the rewards the algorithm trained on (IQL's scaled ones: Algorithm.prepare_dataset)."""
    cfg = OmegaConf.create(job.config)
    key = (OmegaConf.to_yaml(cfg.dataset), cfg.env.name, float(cfg.loss.gamma), job.algo)
    if key not in cache:
        data = load_dataset(cfg.dataset, cfg.env.name).data
        make_algorithm(cfg).prepare_dataset(data)
        cache[key] = float(discounted_returns(data, cfg.loss.gamma).mean())
    return cache[key]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--steps", default="2000,5000,10000,15000,20000")
    parser.add_argument("--data-return", action="store_true", help="add the data's discounted return")
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args(argv)
    steps = [int(s) for s in args.steps.split(",")]
    jobs = [job for job in collect_jobs(*args.sweeps) if job.done]
    if not jobs:
        print("error: no finished job under the given dirs", file=sys.stderr)
        return 2
    groups = group_jobs(jobs)
    returns, cache = {}, {}
    if args.data_return:
        returns = {
            key: np.mean([data_return(job, cache) for job in members]) for key, members in groups.items()
        }
    extra = " data's discounted return |" if returns else ""
    print(
        "| group | seeds | "
        + " | ".join(f"q_data at {s:,}" for s in steps)
        + f" |{extra} recon. error D / D_ood |"
    )
    print("|---|---|" + "---|" * len(steps) + ("---|" if returns else "") + "---|")
    curves = {}
    for (task, name), members in groups.items():
        per_job = [q_curve(job) for job in members]
        curves[(task, name)] = per_job
        means = [np.mean([nearest(c, s) for c in per_job]) for s in steps]
        errors = [job.summary.get("ood_reconstruction_error") for job in members]
        recon = (
            f"{np.mean([e['data'] for e in errors]):.4g} / {np.mean([e['ood'] for e in errors]):.4g}"
            if all(errors)
            else ""
        )
        data_cell = f" {returns[(task, name)]:.1f} |" if returns else ""
        print(
            f"| {task} {name} | {len(members)} | "
            + " | ".join(f"{m:.1f}" for m in means)
            + f" |{data_cell} {recon} |"
        )
    if args.plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        tasks = sorted({task for task, _ in curves})
        fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
        names = sorted({name for _, name in curves})
        colors = {name: plt.cm.tab10(i % 10) for i, name in enumerate(names)}
        for ax, task in zip(axes.flat, tasks):
            for (group_task, name), per_job in curves.items():
                if group_task != task:
                    continue
                common = sorted(set.intersection(*(set(c) for c in per_job)))
                ax.plot(
                    common, [np.mean([c[s] for c in per_job]) for s in common], color=colors[name], label=name
                )
            for value in sorted({v for (group_task, _), v in returns.items() if group_task == task}):
                ax.axhline(
                    value, color="black", linestyle="--", linewidth=1, label="data's discounted return"
                )
            ax.axhline(0.0, color="grey", linewidth=0.5)  # CQL pushes q_data below zero early on
            ax.set_title(task, fontsize="medium")
            ax.set_xlabel("gradient step")
            ax.set_ylabel("q_data (mean Q on the data), mean over seeds")
        legend = {}
        for ax in axes.flat:
            for handle, name in zip(*ax.get_legend_handles_labels()):
                legend.setdefault(name, handle)
        fig.tight_layout()
        fig.legend(
            legend.values(), legend, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize="small"
        )
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=80, bbox_inches="tight")
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
