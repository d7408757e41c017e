"""D_ood generation speed: states/s for halfcheetah-sized states (17 dims, latent 7).

    python benchmarks/ood_generation.py [--states 1000000] [--chunk 4096] [--threads 2] [--device cuda]

Compares perturb_states (closed-form ReLU-MLP Jacobians + a batched Cholesky
null-space projection, chunked) with a naive reference that handles one state at a time
(torch.autograd.functional.jacobian, then an SVD), and reports the peak memory
growth beyond the output tensor.
"""

import argparse
import resource
import time

import torch

from oscar_torchrl import StateVAE, perturb_states


def naive(vae, states, alpha, generator):
    out = torch.empty_like(states)
    for i, s in enumerate(states):
        z = vae.encode(s[None])[0][0]
        jac = torch.autograd.functional.jacobian(vae.decode, z)
        u, _, _ = torch.linalg.svd(jac, full_matrices=True)
        null = u[:, jac.shape[1] :]
        v = null @ torch.randn(null.shape[1], generator=generator)
        out[i] = s + alpha * v / v.norm()
    return out


def max_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--naive-states", type=int, default=2_000)
    parser.add_argument("--chunk", type=int, default=4096)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--compile",
        action="store_true",
        help="compile=true: compiles only a vmap(jacfwd) fallback decoder, so a no-op for StateVAE's",
    )
    parser.add_argument(
        "--device", default="cpu", help="where the VAE and the states live (the naive reference stays on CPU)"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    vae = StateVAE(17).eval().requires_grad_(False).to(device)
    start = time.perf_counter()
    perturb_states(
        vae, torch.randn(args.chunk, 17, device=device), 0.01, chunk_size=args.chunk, compile=args.compile
    )  # warm-up
    warmup_s = time.perf_counter() - start
    states = torch.randn(args.states, 17, device=device)
    rss_before = max_rss_mb()
    generator = torch.Generator(device=device).manual_seed(0)
    start = time.perf_counter()
    ood = perturb_states(vae, states, 0.01, generator=generator, chunk_size=args.chunk, compile=args.compile)
    if device.type == "cuda":
        torch.cuda.synchronize()
    fast = args.states / (time.perf_counter() - start)
    growth = max_rss_mb() - rss_before - ood.numel() * 4 / 2**20
    distance = (ood - states).norm(dim=-1)
    start = time.perf_counter()
    naive(vae.cpu(), states[: args.naive_states].cpu(), 0.01, torch.Generator().manual_seed(0))
    slow = args.naive_states / (time.perf_counter() - start)
    print(
        f"device {device}, threads {torch.get_num_threads()}, chunk {args.chunk}, compile {args.compile} "
        f"(warm-up {warmup_s:.1f} s)"
    )
    print(f"  perturb_states: {fast:,.0f} states/s over {args.states:,} states")
    print(
        f"  naive (autograd jacobian + SVD per state): {slow:,.0f} states/s over {args.naive_states:,} states"
    )
    print(f"  speed-up {fast / slow:.0f}x; peak memory growth beyond the output: {growth:.0f} MiB")
    print(f"  distance min {distance.min():.7f} max {distance.max():.7f}")


if __name__ == "__main__":
    main()
