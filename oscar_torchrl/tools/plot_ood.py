"""A picture of D and D_ood, as the paper's Fig. A1: where the OOD states lie.

    python -m oscar_torchrl.tools.plot_ood <run dir> [--samples 500] [--alpha A] [--out FILE]

From a finished (or checkpointed) OSCAR run it rebuilds D_ood exactly as the
run did (the run's VAE, D_ood's seed and chunk size), takes ``--samples``
dataset states with their OOD counterparts and draws (left) a 2-D PCA of both,
fitted on D's sample, with a line from each state to its OOD state, and (right)
the VAE's reconstruction error of D and of D_ood, which is what puts D_ood off
the manifold. The paper draws Fig. A1 with alpha = 5 and t-SNE: at the
training alpha (0.01) the two clouds coincide at this scale, so ``--alpha``
redraws the same directions v at another distance.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

__all__ = ["ood_embedding", "main"]


def pca_2d(reference: torch.Tensor, *others: torch.Tensor) -> list[torch.Tensor]:
    """Projects ``reference`` and ``others`` on the two leading principal axes of ``reference``."""
    mean = reference.mean(0)
    _, _, vh = torch.linalg.svd(reference - mean, full_matrices=False)
    return [(x - mean) @ vh[:2].T for x in (reference, *others)]


def ood_embedding(run_dir: Path, samples: int = 500, alpha: float | None = None, seed: int = 0) -> dict:
    """D's sample, its D_ood counterparts, their PCA coordinates and reconstruction errors."""
    from oscar_torchrl.manifold import StateVAE, perturb_states
    from oscar_torchrl.train.checkpoint import CheckpointDir
    from oscar_torchrl.train.config import ConfigError
    from oscar_torchrl.train.trainer import load_dataset, resolve_device

    config_path = run_dir / "config.yaml"
    if not config_path.exists():
        raise ConfigError(f"{run_dir} holds no config.yaml: not a training run dir")
    cfg = OmegaConf.load(config_path)
    algo = OmegaConf.select(cfg, "algo.name", default="oscar")
    checkpoint = CheckpointDir(run_dir / "checkpoints").load_latest(map_location="cpu")
    if checkpoint is None:
        raise ConfigError(f"{run_dir} holds no readable checkpoint")
    if checkpoint.get("vae") is None:
        raise ConfigError(f"{run_dir} was trained with algo={algo}, which builds no VAE or D_ood")
    # the run's device: D_ood's directions were drawn from a generator there
    device = resolve_device(cfg.device)
    vae = StateVAE(**checkpoint["vae_config"]).to(device)
    vae.load_state_dict(checkpoint["vae"])
    vae.eval()
    states = load_dataset(cfg.dataset, cfg.env.name, cfg.progress).data.get("observation").to(device)
    alpha = cfg.ood.alpha if alpha is None else alpha
    # the whole of D_ood from its seed, so that each drawn pair is the run's own (v scaled to alpha)
    generator = torch.Generator(device=device).manual_seed(checkpoint["ood_seed"])
    ood = perturb_states(vae, states, alpha, generator=generator, chunk_size=cfg.ood.chunk_size).cpu()
    states, vae = states.cpu(), vae.cpu()
    pick = torch.randperm(states.shape[0], generator=torch.Generator().manual_seed(seed))[
        : min(samples, states.shape[0])
    ]
    data, ood = states[pick], ood[pick]
    with torch.no_grad():
        errors = [(x - vae(x)).pow(2).sum(-1) for x in (data, ood)]
    data_2d, ood_2d = pca_2d(data, ood)
    return {
        "task": f"{cfg.env.name}-{cfg.dataset.name}",
        "ood_alpha": alpha,
        "data": data,
        "ood": ood,
        "data_2d": data_2d,
        "ood_2d": ood_2d,
        "error_data": errors[0],
        "error_ood": errors[1],
    }


def plot(embedding: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    d, o = embedding["data_2d"].numpy(), embedding["ood_2d"].numpy()
    for (x0, y0), (x1, y1) in zip(d, o):
        left.plot([x0, x1], [y0, y1], color="grey", linewidth=0.3, alpha=0.5)
    left.scatter(d[:, 0], d[:, 1], s=6, label="D", color="tab:blue")
    left.scatter(o[:, 0], o[:, 1], s=6, label=f"D_ood (alpha={embedding['ood_alpha']:g})", color="tab:orange")
    left.set_title(f"{embedding['task']}: PCA of {len(d)} states", fontsize="medium")
    left.set_xlabel("PC 1 (of D)")
    left.set_ylabel("PC 2 (of D)")
    left.legend(fontsize="small")
    errors = [embedding["error_data"].numpy(), embedding["error_ood"].numpy()]
    right.hist(errors, bins=40, label=["D", "D_ood"], color=["tab:blue", "tab:orange"], histtype="step")
    right.set_xlabel("VAE reconstruction error ||s - D(E(s))||^2")
    right.set_ylabel("states")
    right.set_title("distance from the learned manifold", fontsize="medium")
    right.legend(fontsize="small")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    from oscar_torchrl.train.trainer import USER_ERRORS

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", type=Path)
    parser.add_argument(
        "--samples", type=int, default=500, help="dataset states drawn (default %(default)s, as in Fig. A1)"
    )
    parser.add_argument(
        "--alpha", type=float, default=None, help="the distance to draw D_ood at (default: the run's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="which states are drawn (default %(default)s)")
    parser.add_argument(
        "--out", type=Path, default=None, help="the PNG (default: <run dir>/ood_embedding.png)"
    )
    args = parser.parse_args(argv)
    if args.samples < 2 or (args.alpha is not None and args.alpha <= 0):
        print("error: --samples must be >= 2 and --alpha > 0", file=sys.stderr)
        return 2
    try:
        embedding = ood_embedding(args.run_dir, args.samples, args.alpha, args.seed)
    except USER_ERRORS as err:
        print(f"error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    out = plot(embedding, args.out or args.run_dir / "ood_embedding.png")
    print(
        f"{embedding['task']}: {len(embedding['data'])} states, D_ood at alpha={embedding['ood_alpha']:g}; "
        f"mean reconstruction error D {embedding['error_data'].mean():.4g} vs D_ood {embedding['error_ood'].mean():.4g}"
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
