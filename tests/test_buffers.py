"""D and D_ood replay buffers, and the joint per-step batch (Algorithm 1, lines 6, 8-9)."""

import pytest
import torch

from oscar_torchrl import (
    OODStateTransform,
    OSCARBatchSampler,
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
    sampler = OSCARBatchSampler(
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


def test_on_the_fly_mode_perturbs_each_sampled_batch(ted):
    rb = make_dataset_buffer(
        ted, batch_size=16, ood_transform=OODStateTransform(StateVAE(5, latent_dim=2), alpha=0.02)
    )
    batch = OSCARBatchSampler(rb).sample()
    torch.testing.assert_close(
        (batch["ood", "observation"] - batch["observation"]).norm(dim=-1), torch.full((16,), 0.02)
    )


def test_batch_larger_than_dataset_is_a_clear_error(ted):
    with pytest.raises(ValueError, match="batch_size"):
        make_dataset_buffer(ted, batch_size=ted.shape[0] + 1)
