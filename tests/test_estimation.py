"""The estimation check: soft returns of hand-made episodes against their closed form, and REDQ's
normalized bias of a critic whose Q is known."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from oscar_torchrl import SACNLoss, make_actor, make_critic
from oscar_torchrl.estimation import estimation_bias, soft_returns, truncation_margin

GAMMA, TEMPERATURE, REWARD, LOG_PROB = 0.9, 0.2, 1.5, -0.7


def closed_form(steps_left: int, reward=REWARD, log_prob=LOG_PROB, temperature=TEMPERATURE, gamma=GAMMA):
    """G_t with n = steps_left rewards r and n - 1 bonuses -tau c after it, then a termination:
    r (1 - g^n) / (1 - g) - tau c g (1 - g^(n-1)) / (1 - g)."""
    n = steps_left
    return reward * (1 - gamma**n) / (1 - gamma) - temperature * log_prob * gamma * (1 - gamma ** (n - 1)) / (
        1 - gamma
    )


def test_soft_returns_of_a_constant_episode_match_the_closed_form():
    steps = 12
    returns = soft_returns(
        torch.full((steps,), REWARD, dtype=torch.float64),
        torch.full((steps,), LOG_PROB, dtype=torch.float64),
        TEMPERATURE,
        GAMMA,
    )
    expected = torch.tensor([closed_form(steps - t) for t in range(steps)], dtype=torch.float64)
    torch.testing.assert_close(returns, expected)
    # the last step has no bonus (nothing is drawn after it), the first has none of its own action's
    assert returns[-1].item() == pytest.approx(REWARD)
    assert returns[-2].item() == pytest.approx(REWARD + GAMMA * (REWARD - TEMPERATURE * LOG_PROB))


def test_each_steps_bonus_is_the_next_actions():
    """Only log pi(a_{t+1}|s_{t+1}) enters G_t: changing the first action's log-prob changes nothing."""
    rewards = torch.tensor([1.0, 0.0, 2.0, -1.0], dtype=torch.float64)
    log_probs = torch.tensor([5.0, -1.0, 0.5, 2.0], dtype=torch.float64)
    g = soft_returns(rewards, log_probs, TEMPERATURE, GAMMA)
    slow = [0.0] * 4
    slow[3] = -1.0
    for t in (2, 1, 0):
        slow[t] = rewards[t].item() + GAMMA * (slow[t + 1] - TEMPERATURE * log_probs[t + 1].item())
    torch.testing.assert_close(g, torch.tensor(slow, dtype=torch.float64))
    log_probs[0] = -30.0
    torch.testing.assert_close(soft_returns(rewards, log_probs, TEMPERATURE, GAMMA), g)


def test_truncation_margin_leaves_out_a_tail_heavier_than_the_tolerance():
    margin = truncation_margin(0.99)
    assert margin == 459 and 0.99**margin <= 0.01 < 0.99 ** (margin - 1)


def constant_critic_loss(q: float, temperature=TEMPERATURE, deterministic_backup=False):
    """A SACNLoss whose two critics output ``q`` everywhere (last layer zero, its bias q)."""
    spec = Bounded(-1, 1, shape=(2,))
    loss = SACNLoss(
        make_actor(3, spec, (8,)),
        make_critic(3, 2, (8,)),
        num_qvalue_nets=2,
        alpha_init=temperature,
        deterministic_backup=deterministic_backup,
    )
    loss.make_value_estimator(gamma=GAMMA)
    with torch.no_grad():
        loss.qvalue_network_params["module", "2", "weight"].zero_()
        loss.qvalue_network_params["module", "2", "bias"].fill_(q)
    return loss


def episode(steps: int, terminated: bool) -> TensorDict:
    g = torch.Generator().manual_seed(steps)
    end = torch.zeros(steps, 1, dtype=torch.bool)
    end[-1] = True
    return TensorDict(
        {
            "observation": torch.randn(steps, 3, generator=g),
            "action": torch.rand(steps, 2, generator=g) * 2 - 1,
            "action_log_prob": torch.full((steps,), LOG_PROB),
            "next": {
                "reward": torch.full((steps, 1), REWARD),
                "terminated": end & terminated,
                "truncated": end & (not terminated),
                "done": end,
            },
        },
        [steps],
    )


def test_normalized_bias_of_a_known_critic_on_a_terminated_episode():
    steps, q = 20, 10.0
    loss = constant_critic_loss(q)
    result = estimation_bias(loss, [episode(steps, terminated=True)])
    g = torch.tensor([closed_form(steps - t) for t in range(steps)], dtype=torch.float64)
    bias = (q - g) / g.abs().mean()
    assert result["bias_states"] == steps
    assert result["q_bias"] == pytest.approx(bias.mean().item(), rel=1e-5)
    assert result["q_bias_std"] == pytest.approx(bias.std().item(), rel=1e-4)
    assert result["soft_return"] == pytest.approx(g.mean().item(), rel=1e-6)
    # a critic at the soft return's mean has a mean bias of 0
    exact = estimation_bias(constant_critic_loss(g.mean().item()), [episode(steps, terminated=True)])
    assert abs(exact["q_bias"]) < 1e-5


def test_a_deterministic_backup_compares_with_the_plain_return():
    steps = 20
    result = estimation_bias(constant_critic_loss(0.0, deterministic_backup=True), [episode(steps, True)])
    plain = sum(closed_form(steps - t, temperature=0.0) for t in range(steps)) / steps
    assert result["soft_return"] == pytest.approx(plain, rel=1e-6)
    assert result["q_bias"] == pytest.approx(-1.0, rel=1e-6)  # Q = 0 against positive returns


def test_a_truncated_episode_keeps_only_the_states_its_missing_tail_cannot_move():
    """At gamma 0.9 the margin is 44 steps (0.9^44 <= 0.01 < 0.9^43): a 50-step truncated episode
    keeps t = 0..6, whose tails are discounted by 0.9^50..0.9^44, a terminated one all 50, and a
    truncated one shorter than the margin none."""
    margin = truncation_margin(GAMMA)
    assert margin == 44
    loss = constant_critic_loss(5.0)
    truncated, terminated = episode(50, terminated=False), episode(50, terminated=True)
    assert estimation_bias(loss, [truncated])["bias_states"] == 7
    assert estimation_bias(loss, [terminated])["bias_states"] == 50
    assert estimation_bias(loss, [truncated, terminated])["bias_states"] == 57
    assert estimation_bias(loss, [episode(43, terminated=False)]) == {"bias_states": 0}
    assert estimation_bias(loss, [episode(44, terminated=False)])["bias_states"] == 1
    # each kept state's return is within the tolerance of the infinite episode's (the value's scale)
    for t in range(7):
        assert math.isclose(closed_form(50 - t), closed_form(100_000), rel_tol=0.01)
    assert not math.isclose(closed_form(50 - 7), closed_form(100_000), rel_tol=0.01)
    kept = estimation_bias(loss, [truncated])["soft_return"]
    assert kept == pytest.approx(sum(closed_form(50 - t) for t in range(7)) / 7, rel=1e-6)


def test_a_max_q_backup_target_has_no_entropy_term():
    """CQL's max backup drops the entropy term, so the check compares with the plain return."""
    from oscar_torchrl import CQLHLoss

    spec = Bounded(-1, 1, shape=(2,))
    kwargs = dict(num_qvalue_nets=2, alpha_init=TEMPERATURE)
    soft = CQLHLoss(make_actor(3, spec, (8,)), make_critic(3, 2, (8,)), **kwargs)
    hard = CQLHLoss(make_actor(3, spec, (8,)), make_critic(3, 2, (8,)), max_q_backup=True, **kwargs)
    assert soft.target_temperature.item() == pytest.approx(TEMPERATURE)
    assert hard.target_temperature.item() == 0.0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_episodes_on_the_cpu_are_checked_against_a_loss_on_the_gpu():
    """The evaluation env is on the CPU, the agent on the GPU: the same result as on the CPU."""
    on_cpu = estimation_bias(constant_critic_loss(10.0), [episode(20, True)])
    on_gpu = estimation_bias(constant_critic_loss(10.0).cuda(), [episode(20, True)])
    assert on_gpu == pytest.approx(on_cpu, rel=1e-5)
