"""Replay buffers for D and D_ood, and the per-step joint batch that OSCARLoss reads.

Algorithm 1 keeps two buffers: D, the dataset's transitions (TED layout), and
D_ood, one perturbed state per dataset state built once after the VAE is fitted
(line 6). Each step draws B transitions from D and, independently, B states from
D_ood (lines 8-9); :class:`JointBatchSource` returns both in one TensorDict,
the OOD states under ``("ood", "observation")``. With ``pairing="paired"`` (not
the paper's Algorithm 1) each transition's OOD state is instead the perturbation
of its own state: the D_ood row at the index D's sampler drew.

Users who do not want to store D_ood append an :class:`OODStateTransform` to D's
buffer instead (``make_dataset_buffer(..., ood_transform=t)``): every sampled
batch then carries fresh OOD states of its own transitions, so it is paired by
construction.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs.transforms import Transform

__all__ = [
    "OOD_KEY",
    "OOD_PAIRINGS",
    "PRIORITY_KEY",
    "SAMPLERS",
    "TED_KEYS",
    "make_dataset_buffer",
    "make_ood_buffer",
    "JointBatchSource",
]

TED_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
OOD_KEY = ("ood", "observation")
#: where a batch carries its per-transition priorities: OSCARLoss writes them, D's sampler reads them
PRIORITY_KEY = "td_error"
# how each step's OOD states relate to its transitions: "independent" (Algorithm 1, lines 8-9)
# or "paired" (the perturbations of the transitions' own states)
OOD_PAIRINGS = ("independent", "paired")
#: how D's transitions are drawn: uniformly (the paper's), or by TorchRL's prioritized sampler
SAMPLERS = ("uniform", "prioritized")


def _check_batch_size(batch_size: int, n: int, what: str) -> None:
    if not 1 <= batch_size <= n:
        raise ValueError(f"batch_size={batch_size} must be between 1 and the size of {what} ({n})")


def make_dataset_buffer(
    data: TensorDictBase,
    batch_size: int,
    *,
    device: torch.device | str | None = None,
    ood_transform: Transform | None = None,
    sampler: str = "uniform",
    priority_alpha: float = 0.6,
    priority_beta: float = 0.4,
    priority_key: NestedKey = PRIORITY_KEY,
) -> TensorDictReplayBuffer:
    """D: a TensorDictReplayBuffer over the dataset's transitions in TED layout.

    Batches of ``batch_size`` are drawn uniformly with replacement (torch's global
    RNG, as TorchRL's samplers do), or with ``sampler="prioritized"`` by TorchRL's
    TensorDictPrioritizedReplayBuffer: P(i) proportional to p_i ** priority_alpha,
    each batch carrying its importance weights under ``"priority_weight"`` (which
    OSCARLoss reads), and ``buffer.update_tensordict_priority(batch)`` after the loss
    has written the batch's TD errors under ``priority_key``.

    Args:
        data: the transitions, one batch dimension, holding :data:`TED_KEYS`
            (as :func:`~oscar_torchrl.load_d4rl_hdf5` returns them).
        batch_size: the transitions drawn per :meth:`sample`.
        device: where the storage lives (default: the data's device, else CPU).
        ood_transform: e.g. an :class:`~oscar_torchrl.OODStateTransform`, appended to
            the buffer: each sampled batch then also carries fresh OOD states of its
            own transitions (D_ood on the fly, instead of :func:`make_ood_buffer`).
        sampler: one of :data:`SAMPLERS`.
        priority_alpha, priority_beta: the prioritized sampler's exponents (Schaul et
            al., 2016): how strongly priorities skew the draw, and how fully the
            importance weights correct for it.
        priority_key: where the batch carries the priorities (OSCARLoss's ``priority`` key).

    Returns:
        The TensorDictReplayBuffer, filled.

    Examples:
        >>> from oscar_torchrl import make_dataset_buffer
        >>> from oscar_torchrl.data.buffers import TED_KEYS
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n, false = 50, torch.zeros(50, 1, dtype=torch.bool)
        >>> data = TensorDict({"observation": torch.randn(n, 3), "action": torch.rand(n, 1),
        ...     "next": {"observation": torch.randn(n, 3), "reward": torch.randn(n, 1),
        ...              "done": false, "terminated": false, "truncated": false}}, [n])
        >>> make_dataset_buffer(data, batch_size=16).sample().batch_size
        torch.Size([16])
    """
    missing = [key for key in TED_KEYS if key not in data.keys(include_nested=True)]
    if missing:
        raise KeyError(f"dataset TensorDict lacks the TED key(s) {missing}")
    if data.ndim != 1:
        raise ValueError(f"dataset TensorDict must have one batch dimension, got {data.batch_size}")
    _check_batch_size(batch_size, data.shape[0], "the dataset")
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    storage = LazyTensorStorage(data.shape[0], device=device or data.device or "cpu")
    if sampler == "prioritized":
        # TorchRL's prioritized sampler draws with numpy's global RNG unless given a generator: its
        # own, seeded from torch's, keeps a seeded run reproducible and its state checkpointable
        generator = torch.Generator().manual_seed(int(torch.randint(2**62, ())))
        buffer = TensorDictPrioritizedReplayBuffer(
            alpha=priority_alpha,
            beta=priority_beta,
            priority_key=priority_key,
            storage=storage,
            batch_size=batch_size,
            generator=generator,
        )
    else:
        buffer = TensorDictReplayBuffer(storage=storage, sampler=RandomSampler(), batch_size=batch_size)
    buffer.extend(data.select(*TED_KEYS))
    if ood_transform is not None:
        buffer.append_transform(ood_transform)
    return buffer


def make_ood_buffer(
    ood_states: torch.Tensor,
    batch_size: int,
    *,
    device: torch.device | str | None = None,
) -> TensorDictReplayBuffer:
    """D_ood (Algorithm 1, line 6) as a replay buffer over given OOD states.

    Build the states once with :func:`~oscar_torchrl.perturb_states` (s + alpha v(s),
    Eq. 2) or an :class:`~oscar_torchrl.OODStateTransform`, then store them here.

    Args:
        ood_states: (N, state_dim), one OOD state per dataset state.
        batch_size: the states drawn per :meth:`sample`, uniformly with replacement.
        device: where the buffer's storage lives (default: the states' device).

    Returns:
        A TensorDictReplayBuffer whose entries hold the OOD state under ``("ood",
        "observation")`` (:data:`OOD_KEY`) and the row of its source state under
        ``("ood", "source_index")``.

    Examples:
        >>> import torch
        >>> from oscar_torchrl import StateVAE, make_ood_buffer, perturb_states
        >>> states = torch.randn(100, 6)
        >>> d_ood = make_ood_buffer(perturb_states(StateVAE(6), states, alpha=0.01), batch_size=32)
        >>> d_ood.sample()["ood", "observation"].shape
        torch.Size([32, 6])
    """
    if ood_states.ndim != 2:
        raise ValueError(f"ood_states must be (N, state_dim), got shape {tuple(ood_states.shape)}")
    _check_batch_size(batch_size, ood_states.shape[0], "D_ood")
    entries = TensorDict(
        {OOD_KEY: ood_states, ("ood", "source_index"): torch.arange(ood_states.shape[0])},
        batch_size=[ood_states.shape[0]],
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(ood_states.shape[0], device=device or ood_states.device),
        sampler=RandomSampler(),
        batch_size=batch_size,
    )
    buffer.extend(entries)
    return buffer


class JointBatchSource:
    """One TensorDict per step: B transitions of D plus B states of D_ood (Algorithm 1, lines 8-9).

    ``pairing="independent"`` (the paper's) draws the B OOD states from D_ood
    independently of the transitions. ``pairing="paired"`` takes, for each
    transition, the D_ood row at the index D's sampler drew for it (the ``"index"``
    entry a TensorDictReplayBuffer adds to its samples), so each OOD state is the
    perturbation of that transition's own state. That needs D_ood built row for row
    from D's states, as :func:`make_ood_buffer` over D's observations is; it works
    with any sampler of D, and draws no random numbers of its own.

    Without ``ood_buffer`` the batch is D's alone, which is what an on-the-fly D (an
    OODStateTransform appended to it, paired by construction) or a SACNLoss run (algo=sac-n)
    needs.

    Args:
        dataset_buffer: D, e.g. from :func:`make_dataset_buffer`.
        ood_buffer: D_ood, e.g. from :func:`make_ood_buffer`.
        pairing: one of :data:`OOD_PAIRINGS`.
        ood_key: where the OOD states go in the batch.
    """

    def __init__(
        self,
        dataset_buffer: TensorDictReplayBuffer,
        ood_buffer: TensorDictReplayBuffer | None = None,
        *,
        pairing: str = "independent",
        ood_key: NestedKey = OOD_KEY,
    ) -> None:
        if pairing not in OOD_PAIRINGS:
            raise ValueError(f"pairing must be one of {', '.join(OOD_PAIRINGS)}, got {pairing!r}")
        if pairing == "paired" and ood_buffer is not None and len(ood_buffer) != len(dataset_buffer):
            raise ValueError(
                f"pairing='paired' needs one D_ood row per transition of D, got {len(ood_buffer)} "
                f"OOD states for {len(dataset_buffer)} transitions"
            )
        self.dataset_buffer = dataset_buffer
        self.ood_buffer = ood_buffer
        self.pairing = pairing
        self.ood_key = ood_key

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """B transitions and their B OOD states; B is the buffers' batch size unless given."""
        batch = self.dataset_buffer.sample(batch_size)
        if self.ood_buffer is None:
            return batch
        if self.pairing == "paired":
            ood = self.ood_buffer[batch.get("index")]
        else:
            ood = self.ood_buffer.sample(batch.shape[0])
        batch.set(self.ood_key, ood.get(OOD_KEY))
        return batch

    @property
    def prioritized(self) -> bool:
        return isinstance(self.dataset_buffer, TensorDictPrioritizedReplayBuffer)

    def update_priority(self, batch: TensorDictBase) -> None:
        """Hands a trained batch's TD errors to D's sampler, if it is prioritized (a no-op otherwise)."""
        if self.prioritized:
            self.dataset_buffer.update_tensordict_priority(batch)

    def sampler_state(self) -> dict | None:
        """A prioritized sampler's state as plain data (its trees' values as tensors, for a checkpoint
        that loads with ``weights_only=True``); None for a uniform sampler, which has none."""
        if not self.prioritized:
            return None
        state = self.dataset_buffer.sampler.state_dict()
        index = torch.arange(len(self.dataset_buffer))
        max_priority, max_index = state["_max_priority"]
        return {
            "rng": self.dataset_buffer._rng.get_state(),
            "sum_tree": torch.as_tensor(state["_sum_tree"][index]),
            "min_tree": torch.as_tensor(state["_min_tree"][index]),
            "max_priority": None if max_priority is None else float(max_priority),
            "max_priority_index": None if max_index is None else int(max_index),
        }

    def load_sampler_state(self, saved: dict | None) -> None:
        """Restores what :meth:`sampler_state` gave, through the sampler's own ``load_state_dict``."""
        if saved is None or not self.prioritized:
            return
        sampler = self.dataset_buffer.sampler
        state = sampler.state_dict()  # copies of the trees, written and handed back
        index = torch.arange(saved["sum_tree"].shape[0])
        state["_sum_tree"][index] = saved["sum_tree"]
        state["_min_tree"][index] = saved["min_tree"]
        state["_max_priority"] = (saved["max_priority"], saved["max_priority_index"])
        sampler.load_state_dict(state)
        self.dataset_buffer._rng.set_state(saved["rng"])

    def __iter__(self) -> Iterator[TensorDictBase]:
        while True:
            yield self.sample()
