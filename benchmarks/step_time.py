"""Full update step time: OSCARLoss (paper config) vs TorchRL's CQLLoss and SACLoss (3 critics).

    python benchmarks/step_time.py [--device cpu|cuda] [--steps 30] [--threads 2] [--compile]

Each step is the loss forward and backward, the Adam step and the target update.
OSCAR's is the trainer's own (the algorithm's make_agent + make_update_step, its default config);
CQL's and SAC's are TorchRL's losses with a plain Adam, as in TorchRL's recipes.
The trainer's SAC-N (SACNLoss, no D_ood) runs beside SACLoss with 3
critics: the SAC half of OSCARLoss against TorchRL's own, the same maths (tested); OSCAR at
beta 0 (the paper's ablation) beside SAC-N, which it should cost.
After warm-up the five alternate step by step in one process, so machine noise
hits them alike; the medians, the OSCAR/CQL and SAC-N/SACLoss ratios are printed, with OSCAR's
achieved GFLOP/s (MLP FLOPs only) against the faster of a dense bmm and
per-critic mm of the step's shapes.
"""

import argparse
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import CQLLoss, SACLoss, SoftUpdate

from oscar_torchrl import make_actor, make_critic
from oscar_torchrl.train.algorithms import make_algorithm
from oscar_torchrl.train.cli.config_groups import register_configs

OBS, ACT, BATCH, N, HIDDEN = 17, 6, 256, 10, (256, 256, 256)


def batch(device):
    g = torch.Generator().manual_seed(0)
    false = torch.zeros(BATCH, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(BATCH, OBS, generator=g),
            "action": torch.rand(BATCH, ACT, generator=g) * 2 - 1,
            ("ood", "observation"): torch.randn(BATCH, OBS, generator=g),
            "next": {
                "observation": torch.randn(BATCH, OBS, generator=g),
                "reward": torch.randn(BATCH, 1, generator=g),
                "done": false,
                "terminated": false,
            },
        },
        [BATCH],
    ).to(device)


def trainer_config(*overrides):
    """The trainer's own default config (the paper's), as train.py composes it."""
    from hydra import compose, initialize_config_dir

    register_configs()
    with initialize_config_dir(
        config_dir=str(Path(__file__).resolve().parents[1] / "oscar_torchrl" / "train" / "conf"),
        version_base="1.3",
    ):
        cfg = compose("config", overrides=list(overrides))
    assert (cfg.loss.num_qvalue_nets, cfg.train.batch_size) == (3, BATCH)
    assert cfg.loss.get("num_random", N) == N  # Eq. 8's samples (SAC-N has none)
    assert tuple(cfg.train.critic_hidden) == HIDDEN
    return cfg


def make_step(kind, device, compile=False, precision="fp32", cudagraphs=False):
    spec = Bounded(-1.0, 1.0, (ACT,), device=device)
    if kind in ("oscar", "oscar-beta0", "sac-n"):
        # exactly the trainer's step: the algorithm's make_agent (its loss, fused Adam, SoftUpdate) and
        # make_update_step; oscar-beta0 is OSCAR at loss.beta=0, the paper's ablation
        algo = kind.removesuffix("-beta0")
        cfg = trainer_config(f"algo={algo}", *(["loss.beta=0"] if kind.endswith("-beta0") else []))
        cfg.cudagraphs, cfg.compile, cfg.train.precision = cudagraphs, compile, precision
        algorithm = make_algorithm(cfg)
        update = algorithm.make_update_step(algorithm.make_agent(OBS, spec, device))
        return lambda data: update(data, 1)
    actor, critic = make_actor(OBS, spec, HIDDEN), make_critic(OBS, ACT, HIDDEN)
    if kind == "cql":
        loss = CQLLoss(actor, critic, num_random=N, loss_function="l2")
    else:
        loss = SACLoss(actor, critic, num_qvalue_nets=3, loss_function="l2")
    loss = loss.to(device)
    loss.make_value_estimator(gamma=0.99)
    keys = [k for k in loss.out_keys if k.startswith("loss_")]
    optim, updater = torch.optim.Adam(loss.parameters(), 3e-4), SoftUpdate(loss, tau=0.005)

    def step(data):
        out = loss(data)
        optim.zero_grad(set_to_none=True)
        sum(out[k] for k in keys).backward()
        optim.step()
        updater.step()
        return out

    return step


def batch_assembly_ms(device, transitions=1_000_000, reps=100):
    """Median ms to draw one step's batch: B transitions of D and B states of D_ood."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from oscar_torchrl import JointBatchSource, make_dataset_buffer

    false = torch.zeros(transitions, 1, dtype=torch.bool)
    data = TensorDict(
        {
            "observation": torch.randn(transitions, OBS),
            "action": torch.rand(transitions, ACT) * 2 - 1,
            "next": {
                "observation": torch.randn(transitions, OBS),
                "reward": torch.randn(transitions, 1),
                "done": false,
                "terminated": false,
                "truncated": false,
            },
        },
        [transitions],
    )
    d_ood = TensorDictReplayBuffer(storage=LazyTensorStorage(transitions, device=device), batch_size=BATCH)
    d_ood.extend(TensorDict({("ood", "observation"): torch.randn(transitions, OBS)}, [transitions]))
    sampler = JointBatchSource(make_dataset_buffer(data, BATCH, device=device), d_ood)
    times = []
    for i in range(reps + 10):
        sync(device)
        start = time.perf_counter()
        sampler.sample()
        sync(device)
        if i >= 10:
            times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def mlp_macs(sizes):
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def oscar_flops():
    critic = mlp_macs([OBS + ACT, *HIDDEN, 1])
    actor = mlp_macs([OBS, *HIDDEN, 2 * ACT])
    k = 3
    rows_critic = k * (BATCH + 2 * N * BATCH)
    macs = (
        3 * rows_critic * critic  # current critics: forward + 2x backward
        + k * BATCH * critic  # target critics, forward
        + 2 * k * BATCH * critic  # actor loss's critic: forward + input-gradient backward
        + 3 * BATCH * actor  # actor with gradient
        + 2 * BATCH * actor  # actor without gradient (next states, OOD states)
    )
    return 2 * macs


def matmul_gflops(device, rows=BATCH * (2 * N + 1), width=HIDDEN[0], reps=50):
    """The faster of one bmm over the 3 critics and 3 separate mm, for a (rows, width) x (width, width) layer."""
    a, w = torch.randn(3, rows, width, device=device), torch.randn(3, width, width, device=device)
    best = 0.0
    for run in (lambda: torch.bmm(a, w), lambda: [torch.mm(a[k], w[k]) for k in range(3)]):
        for _ in range(5):
            run()
        sync(device)
        start = time.perf_counter()
        for _ in range(reps):
            run()
        sync(device)
        best = max(best, 2 * 3 * rows * width * width * reps / (time.perf_counter() - start) / 1e9)
    return best


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--compile", action="store_true", help="torch.compile OSCAR's loss, as compile=true does"
    )
    parser.add_argument(
        "--cudagraphs",
        action="store_true",
        help="capture OSCAR's step in a CUDA graph, as cudagraphs=true does",
    )
    parser.add_argument(
        "--precision", default="fp32", choices=["fp32", "bf16"], help="OSCAR's train.precision"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    data = batch(device)
    steps = {
        "oscar": make_step("oscar", device, args.compile, args.precision, args.cudagraphs),
        "cql": make_step("cql", device),
        "sac3": make_step("sac3", device),
        "sac-n": make_step("sac-n", device),
        "oscar-beta0": make_step("oscar-beta0", device),
    }
    for _ in range(args.warmup):
        for step in steps.values():
            step(data.clone())
    times = {kind: [] for kind in steps}
    for _ in range(args.steps):
        for kind, step in steps.items():
            sync(device)
            start = time.perf_counter()
            step(data.clone())
            sync(device)
            times[kind].append(time.perf_counter() - start)
    print(
        f"device {device}, threads {torch.get_num_threads()}, OSCAR compile={args.compile} "
        f"cudagraphs={args.cudagraphs} precision={args.precision}, {args.steps} steps each after "
        f"{args.warmup} warm-up, batch {BATCH}, N {N}, hidden {HIDDEN}"
    )
    for kind, label in (
        ("oscar", "OSCARLoss, 3 critics"),
        ("cql", "CQLLoss, 2 critics"),
        ("sac3", "SACLoss, 3 critics"),
        ("sac-n", "SAC-N (SACNLoss)"),
        ("oscar-beta0", "OSCAR at beta 0"),
    ):
        t = sorted(times[kind])
        print(
            f"  {label:22s} median {1e3 * statistics.median(t):8.2f} ms/step  "
            f"(p10 {1e3 * t[len(t) // 10]:.2f}, p90 {1e3 * t[9 * len(t) // 10]:.2f})"
        )
    oscar, cql = statistics.median(times["oscar"]), statistics.median(times["cql"])
    print(f"  OSCAR/CQL ratio {oscar / cql:.3f}")
    sac_n, sac = statistics.median(times["sac-n"]), statistics.median(times["sac3"])
    print(
        f"  SAC-N/SACLoss ratio {sac_n / sac:.3f} (SACNLoss, the base of OSCARLoss, against TorchRL's SACLoss)"
    )
    beta0 = statistics.median(times["oscar-beta0"])
    print(f"  OSCAR at beta 0: {beta0 / oscar:.3f} of OSCAR's step, {beta0 / sac_n:.3f} of SAC-N's")
    if device.type == "cuda":
        print(
            f"  peak GPU memory {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB (all three losses)"
        )
    assembly = batch_assembly_ms(device)
    print(
        f"  batch assembly (D + D_ood, 1M transitions each): {assembly:.3f} ms = "
        f"{100 * assembly / (1e3 * oscar):.1f}% of OSCAR's step"
    )
    achieved = oscar_flops() / oscar / 1e9
    dense = matmul_gflops(device)
    print(
        f"  OSCAR achieved {achieved:.1f} GFLOP/s (MLP FLOPs {oscar_flops() / 1e9:.2f} G/step); "
        f"dense matmul of the step's shapes {dense:.1f} GFLOP/s -> {100 * achieved / dense:.0f}%"
    )


if __name__ == "__main__":
    main()
