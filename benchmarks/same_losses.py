"""Whether two trees' losses compute alike: every output, gradient and priority of SACNLoss,
OSCARLoss and CQLHLoss over a grid of their options, from fixed seeds, compared bit for bit.

    PYTHONPATH=<tree a> python benchmarks/same_losses.py --write a.pt
    PYTHONPATH=<tree b> python benchmarks/same_losses.py --write b.pt
    python benchmarks/same_losses.py --compare a.pt b.pt [--rename OLD=NEW ...]

The grid: beta 0, 0.5 and 5 (OSCARLoss and CQLHLoss), the Lagrange weight, max_q_backup,
deterministic_backup, the three reductions and CQLHLoss's next_state_actions; each configuration's
forward, its sub-losses (qvalue_loss, conservative_loss, actor_loss, alpha_loss) and the gradients
of forward's summed losses. A configuration a tree's constructor refuses is listed, not compared.
"""

import argparse
import itertools

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

OBS, ACT, B, N, HIDDEN = 5, 3, 16, 4, (16, 16)


def make_batch() -> TensorDict:
    g = torch.Generator().manual_seed(0)
    false = torch.zeros(B, 1, dtype=torch.bool)
    terminated = false.clone()
    terminated[3] = True
    return TensorDict(
        {
            "observation": torch.randn(B, OBS, generator=g),
            "action": torch.rand(B, ACT, generator=g) * 2 - 1,
            ("ood", "observation"): torch.randn(B, OBS, generator=g),
            "next": {
                "observation": torch.randn(B, OBS, generator=g),
                "reward": torch.randn(B, 1, generator=g),
                "done": terminated.clone(),
                "terminated": terminated,
            },
        },
        [B],
    )


def configurations():
    """(loss name, kwargs) for the grid."""
    reductions = ("mean", "sum", "none")
    for reduction, deterministic in itertools.product(reductions, (False, True)):
        yield "sacn", {"reduction": reduction, "deterministic_backup": deterministic}
    for leaf in ("oscar", "cqlh"):
        for beta, lagrange, backup, reduction in itertools.product(
            (0.0, 0.5, 5.0), (False, True), (False, True), reductions
        ):
            if lagrange and beta == 0:
                continue  # refused: the multiplier tunes beta's term
            kw = {"beta": beta, "with_lagrange": lagrange, "max_q_backup": backup, "reduction": reduction}
            if lagrange:
                kw["lagrange_thresh"] = 1.0
            yield leaf, kw
            if leaf == "cqlh" and not lagrange:
                yield leaf, {**kw, "next_state_actions": True}


def fingerprint(name: str, kw: dict) -> dict[str, torch.Tensor]:
    from oscar_torchrl import CQLHLoss, OSCARLoss, SACNLoss, make_actor, make_critic

    cls = {"sacn": SACNLoss, "oscar": OSCARLoss, "cqlh": CQLHLoss}[name]
    if name != "sacn":
        kw = {"num_random": N, **kw}
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (ACT,))
    loss = cls(make_actor(OBS, spec, HIDDEN), make_critic(OBS, ACT, HIDDEN), num_qvalue_nets=3, **kw)
    loss.make_value_estimator(gamma=0.9)
    values = {}
    data = make_batch()
    torch.manual_seed(1)
    out = loss(data)
    total = sum(value.sum() for key, value in out.items() if key.startswith("loss_"))
    total.backward()
    values.update({f"forward/{key}": value.detach() for key, value in out.items()})
    values["forward/priority"] = data.get(loss.tensor_keys.priority)
    values.update({f"grad/{n}": p.grad for n, p in loss.named_parameters() if p.grad is not None})
    for sub in ("qvalue_loss", "conservative_loss", "actor_loss", "alpha_loss"):
        if hasattr(loss, sub):
            torch.manual_seed(2)
            value, metadata = getattr(loss, sub)(make_batch())
            values[f"{sub}/loss"] = value.detach()
            values.update({f"{sub}/{key}": v.detach() for key, v in metadata.items()})
    return values


def write(path: str) -> None:
    torch.set_num_threads(1)
    results, refused = {}, []
    for name, kw in configurations():
        label = f"{name} {sorted(kw.items())}"
        try:
            results[label] = fingerprint(name, dict(kw))
        except (TypeError, ValueError) as err:
            refused.append(f"{label}: {str(err).splitlines()[0]}")
    torch.save({"results": results, "refused": refused}, path)
    print(f"{len(results)} configurations written to {path}; {len(refused)} refused by this tree")
    for line in refused:
        print("  refused:", line)


def compare(a: str, b: str, renames: dict[str, str]) -> int:
    """Prints each configuration that differs and how; ``renames`` maps a's entry names to b's."""
    first, second = torch.load(a), torch.load(b)
    identical = differing = 0
    for label in sorted(first["results"].keys() | second["results"].keys()):
        x, y = first["results"].get(label), second["results"].get(label)
        if x is not None:
            x = {"/".join(renames.get(part, part) for part in key.split("/")): v for key, v in x.items()}
        if x is None or y is None:
            print(f"{label}: only in {'b' if x is None else 'a'}")
            differing += 1
            continue
        notes = [f"{key} only in {'b' if key not in x else 'a'}" for key in sorted(x.keys() ^ y.keys())]
        notes += [key for key in sorted(x.keys() & y.keys()) if not torch.equal(x[key], y[key])]
        if notes:
            differing += 1
            print(f"{label}: differs in {', '.join(notes)}")
        else:
            identical += 1
    print(f"{identical} configurations identical bit for bit, {differing} differing or missing")
    return 1 if differing else 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="PATH")
    group.add_argument("--compare", nargs=2, metavar=("A", "B"))
    parser.add_argument(
        "--rename", action="append", default=[], metavar="OLD=NEW", help="an entry renamed in B"
    )
    args = parser.parse_args()
    if args.write:
        write(args.write)
    else:
        raise SystemExit(compare(*args.compare, dict(r.split("=", 1) for r in args.rename)))
