"""The report's plots: learning curves, the estimation check's Q bias, the aggregate IQM, the
performance profile, and the score against beta."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from oscar_torchrl.report.runs import BETA_ZERO_ALGO, REFERENCE_ALGO, Job, group_jobs
from oscar_torchrl.report.statistics import (
    DEFAULT_RESAMPLES,
    MIN_SEEDS,
    Aggregate,
    bootstrap_ci,
    compared_scores,
    compared_tasks,
    mean,
    performance_profile,
    performance_profile_band,
    seed_interval,
)

__all__ = ["aggregate_bar_labels", "learning_curve", "plot_report", "profile_taus", "profiled_scores"]

PROFILE_POINTS = 101  # the performance profile's taus


def learning_curve(group: Sequence[Job], *, reading: str = "curve", resamples=DEFAULT_RESAMPLES, seed=0):
    """A group's curves of ``reading`` (a Job's ``curve``, the scores, or ``bias_curve``), of its finished
    runs (those the table counts): (seed lines as (steps, values) per run, the steps every run
    evaluated, the mean over runs there, and its interval's low and high (:func:`seed_interval`))."""
    curves = [dict(getattr(job, reading)) for job in group if job.done and getattr(job, reading)]
    lines = [(sorted(c), [c[s] for s in sorted(c)]) for c in curves]
    steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
    values = [[c[s] for c in curves] for s in steps]
    bands = [seed_interval(v, resamples=resamples, seed=seed) for v in values]
    return lines, steps, [float(np.mean(v)) for v in values], [b[0] for b in bands], [b[1] for b in bands]


def profile_taus(scores: dict[str, dict[str, list[float]]]) -> np.ndarray:
    """The performance profile's scores: from 0 (or the lowest run, if below) to the highest run."""
    values = np.concatenate(
        [np.asarray(v, dtype=np.float64) for by_task in scores.values() for v in by_task.values()]
    )
    return np.linspace(min(0.0, values.min()), values.max(), PROFILE_POINTS)


ABLATION = "ablation"
ABLATION_SUFFIX = f" ({ABLATION})"  # a profile's legend label of an ablation


def profiled_scores(jobs: Sequence[Job]) -> dict[str, dict[str, list[float]]]:
    """The performance profile's runs, legend label -> task -> last scores: the algorithms over the
    tasks they share, and each ablation that ran those tasks, labelled with :data:`ABLATION_SUFFIX`."""
    scores, own_tasks, ablations = compared_scores(jobs)
    return {
        f"{name}{ABLATION_SUFFIX}" if name in ablations else name: by_task
        for name, by_task in scores.items()
        if name not in own_tasks
    }


def aggregate_bar_labels(results: Sequence[Aggregate]) -> list[str]:
    """The IQM bars' labels: one aggregated over other tasks than the compared ones says which (the
    table names them), an ablation over the compared tasks says it is one."""
    return [
        f"{r.label}\n({r.tasks[0] if len(r.tasks) == 1 else f'{len(r.tasks)} tasks'} only)"
        if r.own_tasks
        else f"{r.label}\n({ABLATION})"
        if r.ablation
        else r.label
        for r in results
    ]


def _curve_panels(
    plt, groups, tasks, colors, reading, ylabel, title, path, *, resamples, seed, zero_line=False
):
    """One panel per task of every group's :func:`learning_curve` of ``reading``, the legend below: ``path``."""
    names = sorted({name for _, name in groups})
    columns = min(len(tasks), 2)
    rows = math.ceil(len(tasks) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.2 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        for name in names:
            lines, steps, means, lows, highs = learning_curve(
                groups.get((task, name), []), reading=reading, resamples=resamples, seed=seed
            )
            if not lines:
                continue
            for seed_steps, seed_values in lines:
                ax.plot(seed_steps, seed_values, color=colors[name], linewidth=0.6, alpha=0.45)
            ax.plot(steps, means, marker=".", color=colors[name], linewidth=1.8, label=name)
            if len(lines) > 1:
                ax.fill_between(steps, lows, highs, color=colors[name], alpha=0.2)
        if zero_line:
            ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_title(task, fontsize="medium")
        ax.set_xlabel("gradient step")
        ax.set_ylabel(ylabel)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    legend = {}  # every group once, whichever panels it appears in
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(name, handle)
    handles, labels = list(legend.values()), list(legend)
    # as many legend columns as fit the figure's width at about 0.07 inch a character, below the
    # panels; the saved image's bounding box takes in the whole legend (bbox_inches="tight")
    per_column = 0.07 * max((len(label) for label in labels), default=0) + 0.6
    ncol = max(1, min(len(labels), int(fig.get_figwidth() // per_column)))
    fig.suptitle(
        f"{title}\n(with fewer than {MIN_SEEDS} seeds the band is the seeds' range)", fontsize="medium"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    if labels:  # none while every job of the dirs is unfinished: empty panels, no legend
        fig.legend(
            handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol, fontsize="small"
        )
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return path


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return path


def _aggregate_figure(plt, results: Sequence[Aggregate], colors, path: Path) -> Path:
    """aggregate_iqm.png: each label's IQM of the last scores with its stratified bootstrap CI."""
    fig, ax = plt.subplots(figsize=(7.5, 0.5 * len(results) + 1.5))
    ordered = results[::-1]
    lows = [r.iqm - r.iqm_ci[0] if not math.isnan(r.iqm_ci[0]) else 0 for r in ordered]
    highs = [r.iqm_ci[1] - r.iqm if not math.isnan(r.iqm_ci[1]) else 0 for r in ordered]
    ax.barh(
        aggregate_bar_labels(ordered),
        [r.iqm for r in ordered],
        xerr=[lows, highs],
        capsize=3,
        color=[colors.get(r.label, "grey") for r in ordered],
    )
    ax.set_xlabel("IQM of the last normalized score, 95% stratified bootstrap CI")
    ax.set_title(f"aggregate over {len(compared_tasks(results))} task(s)", fontsize="medium")
    return _save(plt, fig, path)


def _profile_figure(plt, profiled, colors, path: Path, *, resamples: int, seed: int) -> Path:
    """performance_profile.png: the fraction of runs above each tau, with its stratified bootstrap
    band; an ablation dashed in its algorithm's colour."""
    taus = profile_taus(profiled)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name, by_task in sorted(profiled.items()):
        samples = list(by_task.values())
        low, high = performance_profile_band(samples, taus, resamples=resamples, seed=seed)
        group = name.removesuffix(ABLATION_SUFFIX)
        color = colors.get(group, "grey")
        linestyle = "--" if group != name else "-"
        ax.plot(taus, performance_profile(samples, taus), color=color, linestyle=linestyle, label=name)
        ax.fill_between(taus, low, high, color=color, alpha=0.2)
    shared = sorted({task for by_task in profiled.values() for task in by_task})
    runs = ", ".join(
        f"{name} {sum(map(len, by_task.values()))}" for name, by_task in sorted(profiled.items())
    )
    ax.set_xlabel("normalized score tau (last evaluation)")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(
        f"performance profile over {', '.join(shared)}\n(runs: {runs}; 95% stratified bootstrap band)",
        fontsize="medium",
    )
    ax.legend(fontsize="small")
    return _save(plt, fig, path)


def beta_lines(jobs: Sequence[Job]) -> dict[tuple[str, float], dict[float, list[float]]]:
    """OSCAR's beta ablation (Table 3): (task, alpha) -> beta -> last scores, for the lines with more
    than one beta. SAC-N is OSCAR at beta = 0, with no D_ood, so it sits on every alpha's line."""
    done = [job for job in jobs if job.done]
    lines = defaultdict(lambda: defaultdict(list))
    for job in done:
        if job.algo == REFERENCE_ALGO:
            lines[(job.task, job.ood_alpha)][job.beta].append(job.last_score)
    for job in done:
        if job.algo == BETA_ZERO_ALGO:
            for task, alpha in [key for key in lines if key[0] == job.task]:
                lines[(task, alpha)][0.0].append(job.last_score)
    return {key: by_beta for key, by_beta in lines.items() if len(by_beta) > 1}


def _beta_figure(plt, lines, path: Path, *, resamples: int, seed: int) -> Path:
    """score_vs_beta.png: OSCAR's last score against beta, one line per task and alpha."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for (task, alpha), by_beta in sorted(lines.items()):
        betas = sorted(by_beta)
        means = [np.mean(by_beta[b]) for b in betas]
        cis = [bootstrap_ci([by_beta[b]], mean, resamples=resamples, seed=seed) for b in betas]
        err = [
            [0 if math.isnan(lo) else m - lo for m, (lo, _) in zip(means, cis)],
            [0 if math.isnan(hi) else hi - m for m, (_, hi) in zip(means, cis)],
        ]
        ax.errorbar(betas, means, yerr=err, marker="o", capsize=3, label=f"{task}, alpha={alpha:g}")
    ax.set_xscale("symlog", linthresh=0.5)
    ax.set_xlabel("beta (0: SAC-N)")
    ax.set_ylabel("last normalized score")
    ax.set_title("OSCAR against beta: mean over seeds, 95% bootstrap CI", fontsize="medium")
    ax.legend(fontsize="small")
    return _save(plt, fig, path)


def plot_report(
    jobs: Sequence[Job],
    results: Sequence[Aggregate],
    out_dir: Path,
    *,
    resamples=DEFAULT_RESAMPLES,
    seed=0,
) -> list[Path]:
    """learning_curves.png, q_bias.png (where a run has the estimation check), aggregate_iqm.png (of
    ``results``, :func:`aggregate`'s), performance_profile.png and, when beta varies,
    score_vs_beta.png in ``out_dir``; ``resamples`` for the curves', the profile's and beta's intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_jobs(jobs)
    tasks = sorted({task for task, _ in groups})
    names = sorted({name for _, name in groups})
    colors = {name: plt.cm.tab10(i % 10) for i, name in enumerate(names)}
    bootstrap = {"resamples": resamples, "seed": seed}

    scores_title = "learning curves: each seed (thin), the mean over seeds with its 95% bootstrap CI"
    written = [
        _curve_panels(plt, groups, tasks, colors, "curve", "normalized score", scores_title,
                      out_dir / "learning_curves.png", **bootstrap)
    ]  # fmt: skip
    if any(job.done and job.bias_curve for job in jobs):
        bias_title = (
            "estimation check: normalized Q bias (Q - soft return) / mean |soft return|, stochastic policy;\n"
            "each seed (thin), the mean over seeds with its 95% bootstrap CI"
        )
        written.append(
            _curve_panels(plt, groups, tasks, colors, "bias_curve", "normalized Q bias", bias_title,
                          out_dir / "q_bias.png", zero_line=True, **bootstrap)
        )  # fmt: skip
    if results:
        written.append(_aggregate_figure(plt, results, colors, out_dir / "aggregate_iqm.png"))
    profiled = profiled_scores(jobs)
    if profiled:
        written.append(
            _profile_figure(plt, profiled, colors, out_dir / "performance_profile.png", **bootstrap)
        )
    lines = beta_lines(jobs)
    if lines:
        written.append(_beta_figure(plt, lines, out_dir / "score_vs_beta.png", **bootstrap))
    return written
