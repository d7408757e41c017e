"""The manifold maths: the VAE (Alg. 1 l.5), its Jacobian (Eq. 1) and the null-space perturbation (Eq. 2)."""

import math

import pytest
import torch

from oscar_torchrl import StateVAE, decoder_jacobian, fit_state_vae, null_space_directions, perturb_states
from oscar_torchrl.manifold import (
    DIRECTIONS,
    _has_closed_form_jacobian,
    reconstruction_error,
    relu_mlp_jacobian,
    vae_loss,
)

STATE_DIM, SUBSPACE_DIM = 8, 3


@pytest.fixture(scope="module")
def linear_manifold():
    """States on a known 3-dim linear subspace of R^8, plus tiny noise, and a VAE fitted to them."""
    g = torch.Generator().manual_seed(0)
    basis, _ = torch.linalg.qr(torch.randn(STATE_DIM, SUBSPACE_DIM, generator=g))  # orthonormal
    coords = 2.0 * torch.randn(4000, SUBSPACE_DIM, generator=g)
    states = coords @ basis.T + 1e-4 * torch.randn(4000, STATE_DIM, generator=g)
    vae = fit_state_vae(states, steps=3000, batch_size=128, latent_dim=SUBSPACE_DIM, hidden=(64, 64), seed=0)
    return basis, states, vae


def distance_to_subspace(points, basis):
    return (points - (points @ basis) @ basis.T).norm(dim=-1)


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_ood_states_are_at_distance_alpha(linear_manifold, direction):
    _, states, vae = linear_manifold
    alpha = 0.05
    ood = perturb_states(vae, states, alpha, generator=torch.Generator().manual_seed(1), direction=direction)
    distance = (ood - states).norm(dim=-1)
    # float32 rounding of s + alpha * v, relative to the size of s
    tol = 4 * torch.finfo(torch.float32).eps * states.abs().max().item() * math.sqrt(STATE_DIM)
    assert (distance - alpha).abs().max().item() <= tol
    stats = [distance.min(), distance.mean(), distance.median(), distance.max()]
    assert all(abs(s.item() - alpha) <= tol for s in stats)  # the paper's Table 2


def test_ood_states_leave_the_true_subspace(linear_manifold):
    basis, states, vae = linear_manifold
    alpha = 0.05
    ood = perturb_states(vae, states, alpha, generator=torch.Generator().manual_seed(2))
    assert distance_to_subspace(ood, basis).min().item() >= 0.9 * alpha


def tangent_share(vae, states, ood):
    """Each displacement's share of its squared norm in the decoder's tangent space, J(s)'s columns."""
    tangent_basis, _ = torch.linalg.qr(decoder_jacobian(vae, states).double())
    displacement = (ood - states).double().unsqueeze(-1)
    tangent = tangent_basis.transpose(1, 2) @ displacement
    return (tangent.square().sum((1, 2)) / displacement.square().sum((1, 2))).float()


def test_null_space_displacement_has_no_tangent_part_and_isotropic_has_its_share(linear_manifold):
    """E||P_T v||^2 = latent_dim / state_dim for v uniform on the unit sphere; 0 in N(s) (Eq. 2)."""
    _, states, vae = linear_manifold
    null_space, isotropic = (
        perturb_states(vae, states, 0.05, generator=torch.Generator().manual_seed(4), direction=direction)
        for direction in ("null_space", "isotropic")
    )
    assert tangent_share(vae, states, null_space).mean().item() < 1e-4
    # 4000 draws of a Beta(3/2, 5/2) share: its mean's SD is about 0.0035
    assert tangent_share(vae, states, isotropic).mean().item() == pytest.approx(
        SUBSPACE_DIM / STATE_DIM, abs=0.015
    )


def test_isotropic_reconstruction_error_lies_between_the_datas_and_the_null_spaces(linear_manifold):
    """Table 2's statistic: a tangent step is reconstructed, so isotropic D_ood (a share
    latent/state_dim of it tangent) sits nearer the manifold than null-space D_ood at the same alpha."""
    _, states, vae = linear_manifold
    alpha = 0.2
    errors = {"data": reconstruction_error(vae, states).mean().item()}
    for direction in DIRECTIONS:
        ood = perturb_states(
            vae, states, alpha, generator=torch.Generator().manual_seed(5), direction=direction
        )
        errors[direction] = reconstruction_error(vae, ood).mean().item()
    assert errors["data"] < errors["isotropic"] < errors["null_space"]
    # about the normal share, 1 - 3/8, of the null space's excess
    excess = (errors["isotropic"] - errors["data"]) / (errors["null_space"] - errors["data"])
    assert 0.45 < excess < 0.8


def test_null_space_is_the_default_and_draws_eq_2s_states():
    """ood.direction=null_space keeps every run's D_ood: s + alpha v, v from the generator's first draws."""
    torch.manual_seed(0)
    vae, states = StateVAE(9), torch.randn(50, 9)
    default = perturb_states(vae, states, 0.1, generator=torch.Generator().manual_seed(3))
    named = perturb_states(
        vae, states, 0.1, generator=torch.Generator().manual_seed(3), direction="null_space"
    )
    v = null_space_directions(decoder_jacobian(vae, states), torch.Generator().manual_seed(3))
    assert torch.equal(default, named)
    assert torch.equal(default, (states.double() + 0.1 * v.double()).float())


def test_isotropic_directions_are_uniform_on_the_sphere():
    ood = perturb_states(
        StateVAE(5), torch.zeros(40_000, 5), 1.0, torch.Generator().manual_seed(1), direction="isotropic"
    )
    torch.testing.assert_close(ood.T @ ood / ood.shape[0], torch.eye(5) / 5, atol=0.01, rtol=0)
    assert ood.mean(0).abs().max().item() < 0.01


def test_unknown_direction_is_a_clear_error():
    with pytest.raises(ValueError, match="direction must be one of null_space, isotropic, got 'normal'"):
        perturb_states(StateVAE(6), torch.randn(4, 6), 0.1, direction="normal")


def test_a_step_along_the_decoders_jacobian_stays_on_the_subspace(linear_manifold):
    """The control: a step of alpha in J(s)'s column space, the tangent space the VAE learned,
    stays on the manifold (within 0.15 alpha; measured 0.08), where Eq. 2's null-space step leaves
    it by at least 0.9 alpha: the Jacobian, not the step's size, takes D_ood off the manifold."""
    basis, states, vae = linear_manifold
    alpha = 0.05
    tangent_basis, _ = torch.linalg.qr(decoder_jacobian(vae, states))  # (n, state dim, latent dim)
    coefficients = torch.randn(states.shape[0], SUBSPACE_DIM, 1, generator=torch.Generator().manual_seed(3))
    tangent = (tangent_basis @ coefficients).squeeze(-1)
    tangent = tangent / tangent.norm(dim=-1, keepdim=True)
    assert distance_to_subspace(states + alpha * tangent, basis).max().item() < 0.15 * alpha


def test_random_decoder_directions_are_unit_and_normal():
    torch.manual_seed(0)
    vae = StateVAE(17)
    states = torch.randn(500, 17)
    jac = decoder_jacobian(vae, states)
    assert jac.shape == (500, 17, 7)
    v = null_space_directions(jac, torch.Generator().manual_seed(0))
    assert torch.allclose(v.norm(dim=-1), torch.ones(500), atol=1e-6)
    # J^T v ~ 0, relative to the size of J
    residual = (jac.transpose(1, 2) @ v.unsqueeze(-1)).squeeze(-1).norm(dim=-1)
    assert (residual / jac.flatten(1).norm(dim=-1)).max().item() < 1e-5


def test_decoder_jacobian_matches_autograd_per_state():
    torch.manual_seed(1)
    vae = StateVAE(11, latent_dim=4)
    states = torch.randn(5, 11)
    jac = decoder_jacobian(vae, states, chunk_size=2)  # several chunks
    for i in range(5):
        z = vae.encode(states[i : i + 1])[0][0]
        expected = torch.autograd.functional.jacobian(vae.decode, z)
        torch.testing.assert_close(jac[i], expected, rtol=1e-5, atol=1e-6)


def test_closed_form_relu_jacobian_matches_jacfwd():
    torch.manual_seed(2)
    mlp = torch.nn.Sequential(
        torch.nn.Linear(5, 32),
        torch.nn.ReLU(),
        torch.nn.Linear(32, 16),
        torch.nn.ReLU(),
        torch.nn.Linear(16, 9),
    )
    x = torch.randn(64, 5)
    expected = torch.func.vmap(torch.func.jacfwd(mlp))(x)
    torch.testing.assert_close(relu_mlp_jacobian(mlp, x), expected, rtol=1e-5, atol=1e-6)
    single = torch.nn.Sequential(torch.nn.Linear(5, 9))
    jac = relu_mlp_jacobian(single, x)
    torch.testing.assert_close(jac, single[0].weight.expand(64, 9, 5))
    assert jac.is_contiguous() and jac.data_ptr() != single[0].weight.data_ptr()  # a copy, safe to write


def test_state_vae_takes_the_closed_form():
    assert _has_closed_form_jacobian(StateVAE(11))
    assert _has_closed_form_jacobian(StateVAE(11, hidden=()))


class ScaledDecodeVAE(StateVAE):
    def decode(self, latents):
        return 3.0 * torch.tanh(super().decode(latents))


def _tanh_decoder_vae(state_dim=8):
    vae = StateVAE(state_dim, latent_dim=3)
    vae.decoder = torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, state_dim))
    return vae


def _bias_free_vae():
    vae = StateVAE(8, latent_dim=3)
    vae.decoder = torch.nn.Sequential(
        torch.nn.Linear(3, 16, bias=False), torch.nn.ReLU(), torch.nn.Linear(16, 8)
    )
    return vae


@pytest.mark.parametrize(
    "make_vae", [_tanh_decoder_vae, _bias_free_vae, lambda: ScaledDecodeVAE(8, latent_dim=3)]
)
def test_other_decoders_fall_back_to_jacfwd(make_vae):
    torch.manual_seed(3)
    vae = make_vae()
    assert not _has_closed_form_jacobian(vae)
    states = torch.randn(4, 8)
    jac = decoder_jacobian(vae, states)
    for i in range(4):
        z = vae.encode(states[i : i + 1])[0][0]
        torch.testing.assert_close(
            jac[i], torch.autograd.functional.jacobian(vae.decode, z), rtol=1e-5, atol=1e-6
        )


def test_ill_conditioned_jacobian_is_still_projected_out():
    """Singular values spread over 4 decades: J^T v stays at rounding level."""
    g = torch.Generator().manual_seed(4)
    u, _ = torch.linalg.qr(torch.randn(17, 7, generator=g))
    w, _ = torch.linalg.qr(torch.randn(7, 7, generator=g))
    jac = (u * torch.logspace(0, -4, 7) @ w.T).expand(256, 17, 7)
    v = null_space_directions(jac, torch.Generator().manual_seed(5))
    assert (jac.transpose(1, 2) @ v.unsqueeze(-1)).abs().max().item() < 1e-6
    assert (u.T @ v.T).abs().max().item() < 1e-3  # the weakest tangent direction too


@pytest.mark.parametrize("kind", ["zero_column", "duplicate_columns", "all_zero"])
def test_rank_deficient_jacobian_gives_no_nan(kind):
    g = torch.Generator().manual_seed(0)
    jac = torch.randn(64, 6, 3, generator=g)
    if kind == "zero_column":
        jac[:, :, 1] = 0
    elif kind == "duplicate_columns":
        jac[:, :, 2] = jac[:, :, 0]
    else:
        jac.zero_()
    v = null_space_directions(jac, torch.Generator().manual_seed(1))
    assert torch.isfinite(v).all()
    assert torch.allclose(v.norm(dim=-1), torch.ones(64), atol=1e-6)
    assert (jac.transpose(1, 2) @ v.unsqueeze(-1)).abs().max().item() < 1e-5


def test_directions_are_uniform_on_the_null_space():
    """E[v] = 0 and E[v v^T] = P_null / dim(null) for a uniform unit vector in the null space."""
    g = torch.Generator().manual_seed(0)
    jac = torch.randn(1, 5, 2, generator=g).expand(40_000, 5, 2)
    v = null_space_directions(jac, torch.Generator().manual_seed(1))
    q, _ = torch.linalg.qr(jac[0])
    p_null = torch.eye(5) - q @ q.T
    second_moment = v.T @ v / v.shape[0]
    torch.testing.assert_close(second_moment, p_null / 3, atol=0.01, rtol=0)
    assert v.mean(0).abs().max().item() < 0.01


def test_perturbation_is_reproducible_from_the_generator():
    torch.manual_seed(0)
    vae = StateVAE(9)
    states = torch.randn(100, 9)
    a = perturb_states(vae, states, 0.01, generator=torch.Generator().manual_seed(5))
    b = perturb_states(vae, states, 0.01, generator=torch.Generator().manual_seed(5))
    c = perturb_states(vae, states, 0.01, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_perturb_any_batch_shape_and_dtype():
    vae = StateVAE(6)
    states = torch.randn(3, 4, 6, dtype=torch.float64)
    ood = perturb_states(vae, states, 0.02)
    assert ood.shape == states.shape and ood.dtype == torch.float64
    torch.testing.assert_close((ood - states).norm(dim=-1), torch.full((3, 4), 0.02, dtype=torch.float64))


@pytest.mark.parametrize("latent_dim", [0, 6, 9])
def test_latent_dim_out_of_range_is_a_clear_error(latent_dim):
    with pytest.raises(ValueError, match="latent_dim"):
        StateVAE(6, latent_dim=latent_dim)


def test_default_latent_dim_is_the_papers():
    assert StateVAE(17).latent_dim == 7
    assert StateVAE(11).latent_dim == 4
    with pytest.raises(ValueError, match="latent_dim"):
        StateVAE(3)  # int(3 / 2) - 1 = 0


def test_alpha_must_be_positive():
    with pytest.raises(ValueError, match="alpha"):
        perturb_states(StateVAE(6), torch.randn(2, 6), 0.0)


def test_vae_loss_is_summed_squared_error_plus_kl():
    torch.manual_seed(0)
    vae = StateVAE(6, latent_dim=2)
    states = torch.randn(16, 6)
    losses = vae_loss(vae, states, generator=torch.Generator().manual_seed(0))
    mu, log_std = vae.encode(states)
    noise = torch.randn(mu.shape, generator=torch.Generator().manual_seed(0))
    recon = vae.decode(mu + log_std.exp() * noise)
    expected_rec = ((states - recon) ** 2).sum(-1).mean()
    q = torch.distributions.Normal(mu, log_std.exp())
    expected_kl = torch.distributions.kl_divergence(q, torch.distributions.Normal(0.0, 1.0)).sum(-1).mean()
    torch.testing.assert_close(losses["reconstruction"], expected_rec)
    torch.testing.assert_close(losses["kl"], expected_kl)
    torch.testing.assert_close(losses["loss"], expected_rec + expected_kl)


def test_fit_state_vae_is_seeded_reports_progress_and_learns():
    g = torch.Generator().manual_seed(0)
    states = torch.randn(500, 2, generator=g) @ torch.randn(2, 6, generator=g)
    seen = []
    rng_before = torch.get_rng_state()
    a = fit_state_vae(states, steps=300, seed=3, callback=lambda step, losses: seen.append((step, losses)))
    assert torch.equal(torch.get_rng_state(), rng_before)  # the global RNG is left alone
    b = fit_state_vae(states, steps=300, seed=3)
    c = fit_state_vae(states, steps=300, seed=4)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert any(not torch.equal(pa, pc) for pa, pc in zip(a.parameters(), c.parameters()))
    assert [s for s, _ in seen] == list(range(1, 301))
    assert set(seen[0][1]) == {"loss", "reconstruction", "kl"}
    assert seen[-1][1]["reconstruction"] < 0.5 * seen[0][1]["reconstruction"]
    assert not a.training


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_cpu_states_with_a_cuda_vae():
    vae = StateVAE(6).cuda()
    states = torch.randn(10, 6)
    ood = perturb_states(vae, states, 0.01, generator=torch.Generator(device="cuda").manual_seed(0))
    assert ood.device == states.device
    torch.testing.assert_close((ood - states).norm(dim=-1), torch.full((10,), 0.01))


@pytest.mark.slow
def test_compiled_jacobian_matches_eager():
    torch.manual_seed(0)
    vae = _tanh_decoder_vae(9).eval().requires_grad_(False)  # the fallback, the only path that compiles
    states = torch.randn(300, 9)  # 2 full chunks of 128 and a padded one
    torch.testing.assert_close(
        decoder_jacobian(vae, states, chunk_size=128, compile=True),
        decoder_jacobian(vae, states, chunk_size=128),
    )
