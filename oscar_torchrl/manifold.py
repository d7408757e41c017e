"""The state manifold: a VAE over dataset states, its decoder Jacobian (Eq. 1) and
the null-space perturbation that pushes states off the manifold (Eq. 2), and its ablation, an
isotropic direction in the whole state space at the same distance.

Everything below the VAE class is a pure tensor function: it takes tensors (and a
module to differentiate) and returns tensors, with all randomness drawn from an
explicit ``torch.Generator``.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn
from torch.func import jacfwd, vmap

__all__ = [
    "StateVAE",
    "default_latent_dim",
    "vae_loss",
    "fit_state_vae",
    "decoder_jacobian",
    "relu_mlp_jacobian",
    "null_space_directions",
    "isotropic_directions",
    "DIRECTIONS",
    "NULL_SPACE",
    "ISOTROPIC",
    "check_direction",
    "perturb_states",
    "reconstruction_error",
    "check_states",
    "VAE_HIDDEN",
    "CHUNK_SIZE",
]

VAE_HIDDEN = (128, 128)  # Table A1's hidden widths of the VAE's encoder and decoder
#: the states per vmapped Jacobian call: a function's result does not depend on it, but its memory does
CHUNK_SIZE = 4096

LOG_STD_MIN, LOG_STD_MAX = -4.0, 15.0  # d3rlpy's VAE clamps log sigma to this range

#: the directions :func:`perturb_states` pushes a state along: ``null_space``, uniform in N(s), the
#: null space of J(s)^T (Eq. 2, the paper's); ``isotropic``, uniform in the whole state space (an
#: ablation: part of it lies in the tangent space)
DIRECTIONS = (NULL_SPACE, ISOTROPIC) = ("null_space", "isotropic")


def check_direction(direction: str) -> None:
    """Raises ValueError naming :data:`DIRECTIONS` for any other ``direction``."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")


def default_latent_dim(state_dim: int) -> int:
    """The paper's latent size, ``int(state_dim / 2) - 1`` (Appendix B)."""
    return int(state_dim / 2) - 1


def _mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class StateVAE(nn.Module):
    """A Gaussian VAE over states, G = {E, D} of Algorithm 1 (lines 3-5).

    The encoder maps a state to (mu, log sigma) of size ``latent_dim``; the
    decoder maps a latent vector back to a state. Its decoder's Jacobian at
    z = mu(E(s)) spans the tangent space of the data manifold at s (Eq. 1).

    Args:
        state_dim: size of a state.
        latent_dim: size of the latent space; defaults to ``int(state_dim / 2) - 1``.
            Must satisfy ``1 <= latent_dim < state_dim`` so that the manifold has
            a non-empty normal space to perturb into.
        hidden: hidden widths of both MLPs (Table A1: [128, 128]).
    """

    def __init__(
        self,
        state_dim: int,
        latent_dim: int | None = None,
        hidden: Sequence[int] = VAE_HIDDEN,
    ) -> None:
        super().__init__()
        if latent_dim is None:
            latent_dim = default_latent_dim(state_dim)
        if not 1 <= latent_dim < state_dim:
            raise ValueError(
                f"latent_dim must satisfy 1 <= latent_dim < state_dim={state_dim}, "
                f"got latent_dim={latent_dim}"
            )
        self.state_dim = int(state_dim)
        self.latent_dim = int(latent_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.encoder = _mlp(state_dim, self.hidden, 2 * latent_dim)
        self.decoder = _mlp(latent_dim, self.hidden, state_dim)

    def encode(self, states: Tensor) -> tuple[Tensor, Tensor]:
        """Returns (mu, log sigma) of q(z | s)."""
        mu, log_std = self.encoder(states).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def decode(self, latents: Tensor) -> Tensor:
        return self.decoder(latents)

    def forward(self, states: Tensor) -> Tensor:
        """Deterministic reconstruction D(mu(E(s)))."""
        return self.decode(self.encode(states)[0])


def vae_loss(vae: StateVAE, states: Tensor, generator: torch.Generator | None = None) -> dict[str, Tensor]:
    """Algorithm 1, line 5: sum_d (s - s~)^2 + KL(N(mu, sigma) || N(0, I)), batch mean.

    s~ = D(z) with z ~ N(mu, sigma) drawn by reparameterisation.
    """
    mu, log_std = vae.encode(states)
    std = log_std.exp()
    noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
    recon = vae.decode(mu + std * noise)
    reconstruction = (states - recon).pow(2).sum(-1).mean()
    kl = 0.5 * (mu.pow(2) + std.pow(2) - 1.0 - 2.0 * log_std).sum(-1).mean()
    return {"loss": reconstruction + kl, "reconstruction": reconstruction, "kl": kl}


def fit_state_vae(
    observations: Tensor,
    *,
    steps: int = 10_000,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
    device: torch.device | str | None = None,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    latent_dim: int | None = None,
    hidden: Sequence[int] = VAE_HIDDEN,
) -> StateVAE:
    """Fits a :class:`StateVAE` to dataset states (Algorithm 1, lines 2-5).

    Table A1 gives 10,000 "epochs" without defining an epoch; as in the anchors we
    read that as 10,000 gradient steps on mini-batches of ``batch_size`` states
    drawn uniformly with replacement.

    Training is seeded: the same observations, arguments and seed give the same
    weights, and the global RNG is left untouched.

    Args:
        observations: (N, state_dim) dataset states.
        steps: Adam gradient steps.
        batch_size, lr: Table A1's 128 and 1e-3.
        seed: seeds the weight initialisation, the batches and the VAE noise.
        device: where to train; defaults to the observations' device.
        callback: called as ``callback(step, losses)`` after each step, with
            ``losses`` a dict of floats (loss, reconstruction, kl); a trainer
            can drive a progress bar or a logger with it.
        latent_dim, hidden: forwarded to :class:`StateVAE`.

    Returns:
        The fitted VAE, in eval mode.
    """
    if observations.ndim != 2:
        raise ValueError(f"observations must be (N, state_dim), got shape {tuple(observations.shape)}")
    if steps < 0 or batch_size < 1:
        raise ValueError(f"steps must be >= 0 and batch_size >= 1, got {steps} and {batch_size}")
    device = torch.device(device) if device is not None else observations.device
    data = observations.to(device=device, dtype=torch.float32)
    # fork every CUDA generator too: manual_seed reseeds them all
    with torch.random.fork_rng(devices=list(range(torch.cuda.device_count()))):
        torch.manual_seed(seed)
        vae = StateVAE(data.shape[-1], latent_dim=latent_dim, hidden=hidden).to(device)
    generator = torch.Generator(device=device).manual_seed(seed)
    optimizer = torch.optim.Adam(vae.parameters(), lr=lr)
    vae.train()
    for step in range(1, steps + 1):
        index = torch.randint(data.shape[0], (batch_size,), generator=generator, device=device)
        losses = vae_loss(vae, data[index], generator=generator)
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        optimizer.step()
        if callback is not None:
            callback(step, {name: value.item() for name, value in losses.items()})
    return vae.eval()


_COMPILED_JACOBIANS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _is_relu_mlp(module: nn.Module) -> bool:
    """True for exactly an nn.Sequential of Linear (with bias), ReLU, ..., Linear, as :class:`StateVAE` builds.

    Exact types: a subclass may override ``forward``, and then only autograd knows its Jacobian.
    """
    if type(module) is not nn.Sequential or len(module) % 2 == 0:
        return False
    return all(
        type(layer) is nn.ReLU if i % 2 else (type(layer) is nn.Linear and layer.bias is not None)
        for i, layer in enumerate(module)
    )


def _has_closed_form_jacobian(vae: StateVAE) -> bool:
    return type(vae).decode is StateVAE.decode and _is_relu_mlp(vae.decoder)


def relu_mlp_jacobian(mlp: nn.Sequential, inputs: Tensor) -> Tensor:
    """dy/dx of a ReLU MLP (Linear, ReLU, ..., Linear) at a batch of inputs, in closed form.

    Forward mode without dual numbers: J = W_L D_{L-1} W_{L-1} ... D_1 W_1 with D_l
    the diagonal 0/1 ReLU masks, carried as J^T rows (B, in_dim, width) so that each
    layer is one (B * in_dim, width) x (width, width') matmul, faster than ``vmap(jacfwd)``
    (benchmarks/README.md, "D_ood generation"). The derivative of ReLU at 0 is 0, as in autograd.

    Args:
        mlp: an nn.Sequential of Linear, ReLU, ..., Linear.
        inputs: (B, in_dim).

    Returns:
        (B, out_dim, in_dim), contiguous.
    """
    linears = list(mlp)[::2]
    batch, in_dim = inputs.shape
    hidden = inputs
    rows = None  # J^T of the layers so far, (B, in_dim, width)
    for i, linear in enumerate(linears):
        weight_t = linear.weight.t()
        if rows is None:
            rows = weight_t.contiguous().unsqueeze(0)  # contiguous, so that the masked rows are too
        else:
            rows = (rows.reshape(-1, rows.shape[-1]) @ weight_t).view(batch, in_dim, linear.out_features)
        if i < len(linears) - 1:
            pre = torch.addmm(linear.bias, hidden, weight_t)
            mask = (pre > 0).to(pre.dtype).unsqueeze(1)
            rows = rows * mask if i == 0 else rows.mul_(mask)
            hidden = pre.clamp_min_(0)
    return rows.expand(batch, -1, -1).transpose(1, 2).contiguous()  # expand: a single Linear has no batch yet


def _jacfwd_function(vae: StateVAE, compile: bool):
    """vmap(jacfwd) of any decoder, compiled if asked.

    The closed form of a ReLU-MLP decoder is never compiled: it gains nothing
    (benchmarks/README.md, "D_ood generation").
    """
    jac = vmap(jacfwd(vae.decode))
    if not compile:
        return jac
    # one compiled function per VAE, reused by every chunk (the shapes are kept static)
    if vae not in _COMPILED_JACOBIANS:
        _COMPILED_JACOBIANS[vae] = torch.compile(jac, dynamic=False)
    return _COMPILED_JACOBIANS[vae]


def check_states(vae: StateVAE, states: Tensor, where: str, *, same_dtype: bool = False) -> None:
    """One clear error for states that do not fit ``vae``: the wrong dim, a non-float dtype, or
    (with ``same_dtype``) a float dtype other than the VAE's."""
    if states.shape[-1] != vae.state_dim:
        raise ValueError(
            f"{where}: states have dim {states.shape[-1]} but the VAE was fitted on {vae.state_dim}-dim states"
        )
    if not states.is_floating_point():
        raise TypeError(
            f"{where}: states are {states.dtype}; OOD states need floating-point states (e.g. states.float())"
        )
    dtype = next(vae.parameters()).dtype
    if same_dtype and states.dtype != dtype:
        raise TypeError(
            f"{where}: states are {states.dtype} but the VAE is {dtype}: "
            f"pass states.to({dtype}) or the VAE converted with vae.to({states.dtype})"
        )


def decoder_jacobian(
    vae: StateVAE, states: Tensor, chunk_size: int = CHUNK_SIZE, compile: bool = False
) -> Tensor:
    """J(s) = dD(z)/dz at z = mu(E(s)) (Eq. 1), for a batch of states.

    A ReLU-MLP decoder (StateVAE's) goes through :func:`relu_mlp_jacobian`; any
    other decoder through ``vmap(jacfwd(decoder))`` (forward mode: ``latent_dim``
    JVPs per state, fewer than ``state_dim`` VJPs), which ``compile=True`` runs
    through torch.compile (compiled once; the last chunk is padded so that no
    shape recompiles). States are processed ``chunk_size`` at a time so that
    memory is bounded by the chunk, not the dataset.

    Args:
        vae: a :class:`StateVAE` (any module with ``encode``, ``decode``,
            ``state_dim`` and ``latent_dim``).
        states: (B, state_dim), in the VAE's dtype (no silent cast).
        chunk_size: states per chunk; bounds the memory used.
        compile: torch.compile the ``vmap(jacfwd)`` path (the closed form gains nothing).

    Returns:
        (B, state_dim, latent_dim), detached, in the VAE's dtype.

    Raises:
        ValueError, TypeError: states of another dim, or not in the VAE's dtype.
    """
    if states.ndim != 2:
        raise ValueError(f"states must be (B, state_dim), got shape {tuple(states.shape)}")
    check_states(vae, states, "decoder_jacobian", same_dtype=True)
    if states.shape[0] == 0:
        return states.new_zeros(0, vae.state_dim, vae.latent_dim)
    if _has_closed_form_jacobian(vae):
        jac, pad = (lambda latents: relu_mlp_jacobian(vae.decoder, latents)), False
    else:
        jac, pad = _jacfwd_function(vae, compile), compile
    out = []
    with torch.no_grad():
        for chunk in states.split(chunk_size):
            n = chunk.shape[0]
            # contiguous: torch.compile of vmap(jacfwd) mis-traces a strided input (torch 2.13)
            mu = vae.encode(chunk)[0].contiguous()
            if pad and n < chunk_size:
                mu = torch.cat([mu, mu.new_zeros(chunk_size - n, mu.shape[-1])])
            out.append(jac(mu)[:n])
    return out[0] if len(out) == 1 else torch.cat(out)


def null_space_directions(jacobian: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Uniformly random unit vectors v(s) in N(s), the null space of J(s)^T (Eq. 2).

    An isotropic Gaussian projected onto a subspace is isotropic within it, so
    normalising the projection of g ~ N(0, I) onto the orthogonal complement of
    J's column space gives a uniform direction on that subspace's unit sphere.

    The projection is g - J c with (J^T J + lambda I) c = J^T g, solved by a batched
    Cholesky in float64 and applied twice (iterative refinement, as "twice is
    enough" for Gram-Schmidt). The ridge lambda = (max(d, k) eps_32)^2 ||J||_F^2
    plays the part of a rank tolerance: tangent directions whose singular value is
    well below max(d, k) eps_32 ||J||_F (float32's resolution of J) count as null, so
    a rank-deficient J enlarges the null space instead of producing NaN.

    Args:
        jacobian: (B, state_dim, latent_dim) with latent_dim < state_dim.

    Returns:
        (B, state_dim) unit vectors, in the Jacobian's dtype.
    """
    batch, state_dim, latent_dim = jacobian.shape
    if latent_dim >= state_dim:
        raise ValueError(
            f"the null space of J^T is empty unless latent_dim < state_dim, got J of shape {tuple(jacobian.shape)}"
        )
    jac = jacobian.to(torch.float64)
    jac_t = jac.transpose(1, 2)
    gram = jac_t @ jac
    diagonal = gram.diagonal(dim1=1, dim2=2)
    ridge = (
        diagonal.sum(-1, keepdim=True) * (max(state_dim, latent_dim) * torch.finfo(torch.float32).eps) ** 2
    )
    diagonal.add_(ridge + torch.finfo(torch.float64).tiny)
    cholesky, _ = torch.linalg.cholesky_ex(gram)  # positive definite by the ridge
    residual = torch.randn(
        (batch, state_dim, 1), generator=generator, device=jacobian.device, dtype=torch.float64
    )
    for _ in range(2):
        residual = residual - jac @ torch.cholesky_solve(jac_t @ residual, cholesky)
    residual = residual.squeeze(-1)
    norm = residual.norm(dim=-1, keepdim=True)
    return (residual / norm.clamp_min(torch.finfo(torch.float64).tiny)).to(jacobian.dtype)


def isotropic_directions(
    batch: int, state_dim: int, generator: torch.Generator | None = None, device=None
) -> Tensor:
    """Uniformly random unit vectors in the whole state space: g / ||g||, g ~ N(0, I), in float64.

    The ablation of :func:`null_space_directions`: a share latent_dim / state_dim of the squared
    norm lies in the tangent space on average, so the state moves partly along the manifold.

    Returns:
        (batch, state_dim) unit vectors, float64.
    """
    gaussian = torch.randn((batch, state_dim), generator=generator, device=device, dtype=torch.float64)
    return gaussian / gaussian.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)


@torch.no_grad()
def perturb_states(
    vae: StateVAE,
    states: Tensor,
    alpha: float,
    generator: torch.Generator | None = None,
    chunk_size: int = CHUNK_SIZE,
    compile: bool = False,
    direction: str = NULL_SPACE,
) -> Tensor:
    """OOD states s + alpha * v(s) (Eq. 2), v(s) uniform on the unit sphere of N(s).

    ``||s_ood - s|| = alpha`` for every state up to float32 rounding of the sum.
    The result is a function of the generator's state and of ``chunk_size`` (the
    random draws are made chunk by chunk). The output is data: no gradient
    flows through it. ``direction="isotropic"`` draws v(s) uniform on the whole
    state space's unit sphere instead (:func:`isotropic_directions`; no Jacobian).

    Args:
        vae: the fitted :class:`StateVAE` whose manifold the states leave.
        states: (..., state_dim), any leading batch shape, any floating dtype: the
            Jacobian is taken in the VAE's dtype on its device, the sum in float64.
        alpha: the distance of each OOD state from its original (> 0).
        generator: the ``torch.Generator`` (on the VAE's device) the directions are
            drawn from; torch's global RNG when None.
        chunk_size: states per chunk; bounds the memory used.
        compile: :func:`decoder_jacobian`'s.
        direction: one of :data:`DIRECTIONS`.

    Returns:
        The OOD states, shaped, typed and placed like ``states``.

    Raises:
        ValueError, TypeError: alpha <= 0, an unknown direction, states of another dim, or integer states.
    """
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    check_direction(direction)
    check_states(vae, states, "perturb_states")
    vae_param = next(vae.parameters())
    flat = states.reshape(-1, states.shape[-1])
    out = torch.empty_like(flat)
    for start in range(0, flat.shape[0], chunk_size):
        chunk = flat[start : start + chunk_size]
        if direction == ISOTROPIC:
            directions = isotropic_directions(chunk.shape[0], vae.state_dim, generator, vae_param.device)
        else:
            jacobian = decoder_jacobian(
                vae, chunk.to(device=vae_param.device, dtype=vae_param.dtype), chunk_size, compile
            )
            directions = null_space_directions(jacobian, generator)
        directions = directions.to(device=flat.device, dtype=torch.float64)
        out[start : start + chunk_size] = chunk.to(torch.float64) + alpha * directions
    return out.reshape(states.shape)


@torch.no_grad()
def reconstruction_error(vae: StateVAE, states: Tensor, chunk_size: int = CHUNK_SIZE) -> Tensor:
    """Each state's squared distance from the VAE's manifold, ||s - D(mu(E(s)))||^2 (the paper's
    Table 2 compares its mean over D and over D_ood).

    Args:
        vae: a :class:`StateVAE`.
        states: (B, state_dim), on the VAE's device, in its dtype.
        chunk_size: states per chunk; bounds the memory used.

    Returns:
        (B,) errors.
    """
    return torch.cat([(chunk - vae(chunk)).pow(2).sum(-1) for chunk in states.split(chunk_size)])
