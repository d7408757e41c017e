"""D and D_ood replay buffers, and the joint per-step batch (Algorithm 1, lines 6, 8-9)."""

import pytest
import torch
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

from oscar_torchrl import (
    JointBatchSource,
    OODStateTransform,
    StateVAE,
    make_dataset_buffer,
    make_ood_buffer,
    perturb_states,
)
from oscar_torchrl.data import TED_KEYS


def test_dataset_buffer_holds_the_ted_layout(ted):
    rb = make_dataset_buffer(ted, batch_size=8)
    assert len(rb) == ted.shape[0]
    batch = rb.sample()
    assert batch.shape == (8,)
    assert set(TED_KEYS) <= set(batch.keys(include_nested=True, leaves_only=True))


def test_ood_buffer_has_one_perturbed_state_per_dataset_state(ted):
    vae = StateVAE(5, latent_dim=2)
    d_ood = make_ood_buffer(
        perturb_states(vae, ted["observation"], 0.02, generator=torch.Generator().manual_seed(0)),
        batch_size=8,
    )
    assert len(d_ood) == ted.shape[0]
    stored = d_ood[:]
    source = ted["observation"][stored["ood", "source_index"]]
    torch.testing.assert_close(
        (stored["ood", "observation"] - source).norm(dim=-1), torch.full((ted.shape[0],), 0.02)
    )
    again = make_ood_buffer(
        perturb_states(vae, ted["observation"], 0.02, generator=torch.Generator().manual_seed(0)),
        batch_size=8,
    )
    assert torch.equal(again[:]["ood", "observation"], stored["ood", "observation"])


def test_joint_batch_draws_d_and_d_ood_independently(ted):
    vae = StateVAE(5, latent_dim=2)
    sampler = JointBatchSource(
        make_dataset_buffer(ted, batch_size=32),
        make_ood_buffer(perturb_states(vae, ted["observation"], 0.02), batch_size=32),
    )
    batch = sampler.sample()
    assert batch.shape == (32,)
    assert batch["ood", "observation"].shape == (32, 5)
    # the OOD states are not the perturbations of the batch's own states
    distance = (batch["ood", "observation"] - batch["observation"]).norm(dim=-1)
    assert (distance > 0.05).float().mean() > 0.5
    assert next(iter(sampler)).shape == (32,)


def _paired_sampler(ted, alpha, batch_size=32):
    vae = StateVAE(5, latent_dim=2)
    rb = make_dataset_buffer(ted, batch_size=batch_size)
    d_ood = make_ood_buffer(perturb_states(vae, ted["observation"], alpha), batch_size=batch_size)
    return JointBatchSource(rb, d_ood, pairing="paired"), d_ood


def test_paired_batch_holds_the_perturbations_of_its_own_states(ted):
    sampler, d_ood = _paired_sampler(ted, alpha=0.02)
    for _ in range(3):
        batch = sampler.sample()
        # row by row, the OOD state is its transition's own state moved by exactly alpha (Eq. 2) ...
        torch.testing.assert_close(
            (batch["ood", "observation"] - batch["observation"]).norm(dim=-1), torch.full((32,), 0.02)
        )
        # ... and it is D_ood's row built from that state
        assert torch.equal(d_ood[batch["index"]]["ood", "source_index"], batch["index"])


def test_paired_batch_follows_any_sampler_of_d_and_draws_no_random_numbers(ted):
    # without replacement: one epoch visits every transition once, each with its own OOD state
    sampler, _ = _paired_sampler(ted, alpha=0.02, batch_size=16)
    sampler.dataset_buffer._sampler = SamplerWithoutReplacement()
    seen = []
    for _ in range(ted.shape[0] // 16):
        batch = sampler.sample()
        torch.testing.assert_close(
            (batch["ood", "observation"] - batch["observation"]).norm(dim=-1), torch.full((16,), 0.02)
        )
        seen.append(batch["index"])
    assert sorted(torch.cat(seen).tolist()) == list(range(ted.shape[0]))

    # the paired draw consumes only D's sampler's random numbers
    paired, _ = _paired_sampler(ted, alpha=0.02)
    torch.manual_seed(1)
    paired_indices = [paired.sample()["index"] for _ in range(2)]
    torch.manual_seed(1)
    assert all(torch.equal(paired.dataset_buffer.sample()["index"], i) for i in paired_indices)


def test_paired_needs_one_ood_state_per_transition_and_a_known_pairing(ted):
    rb = make_dataset_buffer(ted, batch_size=8)
    short = make_ood_buffer(torch.randn(ted.shape[0] - 1, 5), batch_size=8)
    with pytest.raises(ValueError, match="one D_ood row per transition"):
        JointBatchSource(rb, short, pairing="paired")
    with pytest.raises(ValueError, match="pairing must be one of independent, paired, got 'pared'"):
        JointBatchSource(rb, short, pairing="pared")


def test_on_the_fly_mode_perturbs_each_sampled_batch(ted):
    rb = make_dataset_buffer(
        ted, batch_size=16, ood_transform=OODStateTransform(StateVAE(5, latent_dim=2), alpha=0.02)
    )
    batch = JointBatchSource(rb).sample()
    torch.testing.assert_close(
        (batch["ood", "observation"] - batch["observation"]).norm(dim=-1), torch.full((16,), 0.02)
    )


def test_batch_larger_than_dataset_is_a_clear_error(ted):
    with pytest.raises(ValueError, match="batch_size"):
        make_dataset_buffer(ted, batch_size=ted.shape[0] + 1)
