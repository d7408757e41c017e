"""A small learning check: with beta > 0, Q on OOD states falls below Q on the data (Eq. 8's purpose)."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate

from oscar_torchrl import (
    JointBatchSource,
    OSCARLoss,
    fit_state_vae,
    make_actor,
    make_critic,
    make_dataset_buffer,
    make_ood_buffer,
    perturb_states,
)

OBS, LATENT, ACT = 4, 2, 1


def tiny_offline_problem(n=2000, seed=0):
    """States on a 2-dim plane of R^4; the behaviour policy tracks the first coordinate."""
    g = torch.Generator().manual_seed(seed)
    basis, _ = torch.linalg.qr(torch.randn(OBS, LATENT, generator=g))
    coords = torch.rand(n, LATENT, generator=g) * 2 - 1
    action = (coords[:, :1] + 0.2 * torch.randn(n, ACT, generator=g)).clamp(-1, 1)
    reward = 1.0 - (action - coords[:, :1]).pow(2)
    next_coords = (coords + 0.1 * torch.cat([action, -action], -1)).clamp(-1, 1)
    false = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": coords @ basis.T,
            "action": action,
            "next": {
                "observation": next_coords @ basis.T,
                "reward": reward,
                "done": false,
                "terminated": false,
                "truncated": false,
            },
        },
        [n],
    )


def train(data, d_ood, beta, steps=1500, seed=0):
    torch.manual_seed(seed)
    loss = OSCARLoss(
        make_actor(OBS, Bounded(-1.0, 1.0, (ACT,)), (32, 32)),
        make_critic(OBS, ACT, (32, 32)),
        beta=beta,
        num_random=4,
    )
    loss.make_value_estimator(gamma=0.9)
    updater = SoftUpdate(loss, tau=0.01)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    sampler = JointBatchSource(make_dataset_buffer(data, batch_size=64), d_ood)
    for _ in range(steps):
        out = loss(sampler.sample())
        optim.zero_grad()
        (out["loss_qvalue"] + out["loss_conservative"] + out["loss_actor"] + out["loss_alpha"]).backward()
        optim.step()
        updater.step()
    with torch.no_grad():  # Q on the data's pairs, and at the OOD states with the policy's actions
        batch = sampler.sample(2000)
        q_data = loss.critic_values(loss.state_inputs(batch), batch["action"]).mean()
        ood = loss.conservative_inputs(batch)
        q_ood = loss.critic_values(ood, loss.policy_sample(ood)[0]).mean()
    return q_data.item(), q_ood.item()


@pytest.fixture(scope="module")
def problem():
    data = tiny_offline_problem()
    vae = fit_state_vae(data["observation"], steps=1000, latent_dim=LATENT, hidden=(32, 32))
    d_ood = make_ood_buffer(
        perturb_states(vae, data["observation"], 0.3, generator=torch.Generator().manual_seed(0)),
        batch_size=64,
    )
    return data, d_ood


@pytest.mark.slow
def test_conservative_term_pushes_ood_q_below_data_q(problem):
    data, d_ood = problem
    q_data_0, q_ood_0 = train(data, d_ood, beta=0.0)
    q_data_1, q_ood_1 = train(data, d_ood, beta=1.0)
    gap_0, gap_1 = q_data_0 - q_ood_0, q_data_1 - q_ood_1
    print(
        f"beta=0: q_data={q_data_0:.3f} q_ood={q_ood_0:.3f}; beta=1: q_data={q_data_1:.3f} q_ood={q_ood_1:.3f}"
    )
    assert gap_1 > 0
    assert gap_1 > gap_0 + 0.5
