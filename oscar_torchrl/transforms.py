"""OODStateTransform: a TorchRL Transform that pushes states off the data manifold (Eq. 2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data.tensor_specs import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _set_missing_tolerance

from oscar_torchrl.data.buffers import OOD_KEY
from oscar_torchrl.manifold import (
    CHUNK_SIZE,
    NULL_SPACE,
    StateVAE,
    check_direction,
    check_states,
    perturb_states,
)
from oscar_torchrl.objectives.oscar import APPENDIX_B

__all__ = ["OODStateTransform"]


class OODStateTransform(Transform):
    """Writes s + alpha * v(s), v(s) a random unit vector normal to the VAE manifold (Eq. 1-2).

    The VAE is frozen (no gradients, eval mode, whatever ``train()`` is called
    on the transform). Random directions come from ``generator`` when given, so
    the OOD states are reproducible, and from torch's global RNG otherwise.

    It works as any TorchRL transform does:

    - called on a TensorDict of any batch shape;
    - appended to a replay buffer (``rb.append_transform(t)``): each sampled
      batch then carries its OOD states, the on-the-fly form of D_ood;
    - inside a ``TransformedEnv``, e.g. to test a policy on perturbed
      observations; the observation spec gains the out_keys (or becomes
      unbounded when the states are replaced in place).

    Args:
        vae: a fitted :class:`~oscar_torchrl.StateVAE`.
        alpha: the distance of each OOD state from its original (Eq. 2).
        in_keys: the states to perturb.
        out_keys: where to write the perturbed states; equal to ``in_keys`` to
            replace the states in place.
        chunk_size: states per Jacobian and null-space projection chunk; bounds the memory used.
        generator: a ``torch.Generator`` on the VAE's device, or None.
        direction: ``"null_space"`` (Eq. 2) or ``"isotropic"``, a uniform direction in the whole
            state space at the same distance (an ablation; :data:`~oscar_torchrl.manifold.DIRECTIONS`).

    States must be floating point with the VAE's state dim (integer states would
    lose the perturbation to rounding, so they are refused with the key named).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from oscar_torchrl import StateVAE, OODStateTransform
        >>> t = OODStateTransform(StateVAE(6), alpha=0.01, generator=torch.Generator().manual_seed(0))
        >>> td = t(TensorDict({"observation": torch.randn(4, 5, 6, generator=torch.Generator().manual_seed(1))}, [4, 5]))
        >>> # exactly alpha, to the float32 rounding of s + alpha v - s (about 1e-7 at |s| ~ 3)
        >>> (td["ood", "observation"] - td["observation"]).norm(dim=-1).allclose(torch.full((4, 5), 0.01), rtol=1e-4)
        True
    """

    def __init__(
        self,
        vae: StateVAE,
        alpha: float = APPENDIX_B[None].alpha,
        in_keys: Sequence[NestedKey] = ("observation",),
        out_keys: Sequence[NestedKey] | None = (OOD_KEY,),
        chunk_size: int = CHUNK_SIZE,
        generator: torch.Generator | None = None,
        direction: str = NULL_SPACE,
    ) -> None:
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        check_direction(direction)
        in_keys = list(in_keys)
        out_keys = list(out_keys) if out_keys is not None else list(in_keys)
        if len(in_keys) != len(out_keys):
            raise ValueError(f"in_keys and out_keys differ in length: {in_keys} vs {out_keys}")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.vae = vae.eval().requires_grad_(False)
        self.alpha = float(alpha)
        self.chunk_size = int(chunk_size)
        self.generator = generator
        self.direction = direction

    def train(self, mode: bool = True) -> OODStateTransform:
        super().train(mode)
        self.vae.eval()
        return self

    def _check(self, tensordict: TensorDictBase) -> None:
        for key in self.in_keys:
            states = tensordict.get(key, None)
            if states is not None:
                check_states(self.vae, states, f"OODStateTransform, key {key!r}")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check(tensordict)  # on a TensorDict and on replay-buffer samples
        return super().forward(tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._check(next_tensordict)  # inside a TransformedEnv
        return super()._call(next_tensordict)

    def _apply_transform(self, states: Tensor) -> Tensor:
        return perturb_states(
            self.vae,
            states,
            self.alpha,
            generator=self.generator,
            chunk_size=self.chunk_size,
            direction=self.direction,
        )

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        with _set_missing_tolerance(self, True):
            return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite):
            raise TypeError(f"expected a Composite observation spec, got {type(observation_spec).__name__}")
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            spec = observation_spec.get(in_key, None)
            if spec is None:
                continue
            # A perturbed state may leave the original bounds, so its spec is unbounded.
            new_spec = (
                Unbounded(shape=spec.shape, dtype=spec.dtype, device=spec.device)
                if isinstance(spec, Bounded)
                else spec.clone()
            )
            observation_spec[out_key] = new_spec
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(alpha={self.alpha}, direction={self.direction!r}, in_keys={self.in_keys}, "
            f"out_keys={self.out_keys}, latent_dim={self.vae.latent_dim})"
        )
