"""OSCARLoss against the paper's maths (Eq. 3, 8, 9) and TorchRL's SACLoss."""
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate

from oscar_torchrl import OSCARLoss, make_actor, make_critic

OBS, ACT, B, N = 4, 2, 12, 3
SPEC = Bounded(-1.0, 1.0, (ACT,))


def make_batch(seed=0, b=B, obs_key="observation", action_key="action", ood_key=("ood", "observation"), reward_key="reward"):
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(b, 1, dtype=torch.bool)
    terminated[::5] = True
    return TensorDict(
        {
            obs_key: torch.randn(b, OBS, generator=g),
            action_key: torch.rand(b, ACT, generator=g) * 2 - 1,
            ood_key: torch.randn(b, OBS, generator=g),
            "next": {
                obs_key: torch.randn(b, OBS, generator=g),
                reward_key: torch.randn(b, 1, generator=g),
                "done": terminated.clone(),
                "terminated": terminated,
            },
        },
        [b],
    )


def make_loss(beta=0.5, seed=0, **kw):
    torch.manual_seed(seed)
    loss = OSCARLoss(make_actor(OBS, SPEC, (16, 16)), make_critic(OBS, ACT, (16, 16)), beta=beta, num_random=N, **kw)
    loss.make_value_estimator(gamma=0.9)
    return loss


def total(out):
    return out["loss_qvalue"] + out["loss_conservative"] + out["loss_actor"] + out["loss_alpha"]


def test_gradients_reach_actor_critics_and_log_alpha_but_not_targets():
    loss = make_loss()
    out = loss(make_batch())
    total(out).backward()
    named = dict(loss.named_parameters())
    for prefix in ("actor_network_params", "qvalue_network_params", "log_alpha"):
        grads = [p.grad for name, p in named.items() if name.startswith(prefix)]
        assert grads and all(g is not None and g.abs().sum() > 0 for g in grads), prefix
    targets = [p for name, p in loss.named_buffers() if name.startswith("target_qvalue_network_params")]
    assert targets and all(not t.requires_grad and t.grad is None for t in targets)
    assert loss.num_qvalue_nets == 3
    assert loss.qvalue_network_params["module", "0", "weight"].shape[0] == 3


def test_each_loss_term_reaches_only_its_own_parameters():
    loss = make_loss()
    out = loss(make_batch())

    def touched(term):
        loss.zero_grad(set_to_none=True)
        out[term].backward(retain_graph=True)
        return {name.split(".")[0] for name, p in loss.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}

    assert touched("loss_qvalue") == {"qvalue_network_params"}
    assert touched("loss_conservative") == {"qvalue_network_params"}  # log-probs detached: no actor gradient
    assert touched("loss_actor") == {"actor_network_params"}
    assert touched("loss_alpha") == {"log_alpha"}


def test_beta_zero_is_exactly_sac_with_three_critics():
    oscar = make_loss(beta=0.0)
    torch.manual_seed(0)
    sac = SACLoss(make_actor(OBS, SPEC, (16, 16)), make_critic(OBS, ACT, (16, 16)), num_qvalue_nets=3, loss_function="l2")
    sac.make_value_estimator(gamma=0.9)
    for name in ("actor_network_params", "qvalue_network_params", "target_qvalue_network_params"):
        getattr(sac, name).data.copy_(getattr(oscar, name).data)
    batch = make_batch()
    torch.manual_seed(7)
    out = oscar(batch.clone())
    torch.manual_seed(7)
    ref = sac(batch.clone())
    assert out["loss_conservative"] == 0
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy", "alpha"):
        torch.testing.assert_close(out[key], ref[key], msg=key)


def slow_eq8(loss, data, uniform_action, policy_action, policy_log_prob):
    """Eq. 8 per critic, one state and one sample at a time, in float64."""
    log_u = -ACT * math.log(2.0)  # U(a) = 1/2^|A| on [-1, 1]^|A|
    ood = data["ood", "observation"]
    result = []
    for k in range(loss.num_qvalue_nets):
        critic = loss.qvalue_network

        def q(s, a):
            with loss.qvalue_network_params[k].to_module(critic):
                return critic(TensorDict({"observation": s[None], "action": a[None]}, [1]))["state_action_value"].double().item()

        per_state = []
        for i in range(ood.shape[0]):
            terms = [math.exp(q(ood[i], uniform_action[j, i]) - log_u) for j in range(N)]
            terms += [math.exp(q(ood[i], policy_action[j, i]) - policy_log_prob[j, i].item()) for j in range(N)]
            per_state.append(math.log(sum(terms) / (2 * N)))
        q_data = sum(q(data["observation"][i], data["action"][i]) for i in range(data.shape[0])) / data.shape[0]
        result.append(sum(per_state) / len(per_state) - q_data)
    return torch.tensor(result, dtype=torch.float64)


def test_conservative_term_matches_a_slow_reference_of_eq8():
    loss = make_loss(beta=0.7)
    data = make_batch(seed=3)
    torch.manual_seed(11)
    out = loss(data.clone())
    # replay the forward's random draws: the TD target's next actions, then Eq. 8's samples
    torch.manual_seed(11)
    loss.td_target(data.clone())
    samples = loss.sample_ood_actions(data["ood", "observation"])
    reference = slow_eq8(loss, data, *samples)
    torch.testing.assert_close(out["loss_conservative"].double(), 0.7 * reference.sum(), rtol=1e-5, atol=1e-5)
    # and the vectorised penalty on the same draws
    torch.manual_seed(11)
    loss.td_target(data.clone())
    q_data, q_uniform, q_policy, log_prob = loss.critic_values(data["observation"], data["action"], data["ood", "observation"])
    torch.testing.assert_close(log_prob, samples[2])
    penalty = loss.conservative_penalty(q_data, q_uniform, q_policy, log_prob)
    torch.testing.assert_close(penalty.double(), reference, rtol=1e-5, atol=1e-5)


def test_uniform_samples_cover_the_action_box_and_policy_samples_are_the_actors():
    loss = make_loss(action_spec=Bounded(torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 0.5]), (ACT,)))
    torch.manual_seed(0)
    uniform, policy, log_prob = loss.sample_ood_actions(torch.randn(500, OBS))
    assert uniform.shape == policy.shape == (N, 500, ACT) and log_prob.shape == (N, 500)
    assert uniform[..., 0].min() >= -2 and uniform[..., 0].max() <= 2 and uniform[..., 0].std() > 1
    assert uniform[..., 1].min() >= 0 and uniform[..., 1].max() <= 0.5
    torch.testing.assert_close(loss.uniform_log_prob, -torch.tensor(4.0 * 0.5).log())
    assert not policy.requires_grad and not log_prob.requires_grad


def test_td_target_is_the_soft_backup_from_the_min_target_critic():
    for deterministic_backup in (False, True):
        loss = make_loss(deterministic_backup=deterministic_backup)
        data = make_batch()
        torch.manual_seed(5)
        target = loss.td_target(data)
        torch.manual_seed(5)
        next_obs = data["next", "observation"]
        action, log_prob = loss._policy(next_obs)
        q_next = loss._qvalues(next_obs, action, loss.target_qvalue_network_params).min(0)[0]
        v_next = q_next if deterministic_backup else q_next - loss._alpha * log_prob
        not_terminal = (~data["next", "terminated"]).float().squeeze(-1)
        expected = data["next", "reward"].squeeze(-1) + 0.9 * not_terminal * v_next
        torch.testing.assert_close(target, expected.detach())


def test_set_keys_renames_are_honoured():
    batch_default = make_batch()
    renamed = make_batch(obs_key="obs", action_key="act", ood_key=("perturbed", "obs"), reward_key="rew")
    torch.manual_seed(0)
    actor = make_actor(OBS, SPEC, (16, 16), observation_key="obs")
    loss = OSCARLoss(actor, make_critic(OBS, ACT, (16, 16), observation_key="obs", action_key="act"), beta=0.5, num_random=N)
    loss.set_keys(observation="obs", action="act", ood_observation=("perturbed", "obs"), reward="rew")
    loss.make_value_estimator(gamma=0.9)
    reference = make_loss()
    reference.load_state_dict(loss.state_dict(), strict=False)
    for name in ("actor_network_params", "qvalue_network_params", "target_qvalue_network_params"):
        getattr(reference, name).data.copy_(getattr(loss, name).data)
    torch.manual_seed(1)
    out = loss(renamed)
    torch.manual_seed(1)
    ref = reference(batch_default)
    for key in ("loss_qvalue", "loss_conservative", "loss_actor", "loss_alpha"):
        torch.testing.assert_close(out[key], ref[key], msg=key)
    assert ("perturbed", "obs") in loss.in_keys and ("next", "rew") in loss.in_keys


def test_keyword_dispatch():
    loss = make_loss()
    data = make_batch()
    outputs = loss(
        observation=data["observation"],
        action=data["action"],
        ood_observation=data["ood", "observation"],
        next_observation=data["next", "observation"],
        next_reward=data["next", "reward"],
        next_done=data["next", "done"],
        next_terminated=data["next", "terminated"],
    )
    assert len(outputs) == len(loss.out_keys)
    assert dict(zip(loss.out_keys, outputs))["loss_conservative"].ndim == 0


def test_diagnostics_and_reduction_none():
    loss = make_loss(reduction="none")
    out = loss(make_batch())
    assert out["loss_qvalue"].shape == (B,) and out["loss_actor"].shape == (B,)
    assert out["loss_conservative"].shape == ()
    for key in ("alpha", "entropy", "q_data", "q_ood", "conservative_gap", "td_error"):
        assert not out[key].requires_grad, key
    torch.testing.assert_close(out["conservative_gap"], out["q_data"] - out["q_ood"])


def test_beta_positive_without_ood_states_is_a_clear_error():
    loss = make_loss()
    data = make_batch()
    del data["ood"]
    with pytest.raises(KeyError, match="needs OOD states"):
        loss(data)


def test_beta_zero_runs_on_plain_sac_data_and_still_reports_q_ood():
    loss = make_loss(beta=0.0)
    out = loss(make_batch())
    assert "q_ood" in out.keys()
    data = make_batch()
    del data["ood"]
    assert "q_ood" not in loss(data).keys()


@pytest.mark.parametrize("kw, match", [({"beta": -1}, "beta"), ({"num_random": 0}, "num_random"), ({"loss_function": "huber"}, "loss_function")])
def test_bad_arguments(kw, match):
    with pytest.raises(ValueError, match=match):
        OSCARLoss(make_actor(OBS, SPEC, (8,)), make_critic(OBS, ACT, (8,)), **kw)


def test_soft_update_moves_targets_towards_the_critics():
    loss = make_loss()
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    before = loss.target_qvalue_network_params.clone()
    updater.step()
    after = loss.target_qvalue_network_params
    current = loss.qvalue_network_params
    for key in before.keys(True, True):
        torch.testing.assert_close(after[key], 0.5 * before[key] + 0.5 * current[key].data)


def test_users_own_modules_plug_in():
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

    net = torch.nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[8]), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=SPEC, distribution_class=TanhNormal, return_log_prob=True,
    )
    critic = ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
    loss = OSCARLoss(actor, critic, num_qvalue_nets=2)
    loss.make_value_estimator(gamma=0.99)
    out = loss(make_batch())
    assert torch.isfinite(total(out))


@pytest.mark.parametrize("path", ["qvalues", "per_critic", "batched"])
def test_stacked_mlp_fast_paths_match_vmap_over_the_functional_critic(path):
    from oscar_torchrl import objectives

    loss = make_loss()
    assert loss._mlp_layers == [("0", True), ("2", True), ("4", False)]
    obs, act = torch.randn(7, OBS), torch.rand(7, ACT) * 2 - 1
    params = loss.qvalue_network_params
    layers = [(params["module", name, "weight"], params["module", name, "bias"], relu) for name, relu in loss._mlp_layers]
    if path == "qvalues":  # the dispatch itself: the input layout and the choice of path
        fast = loss._qvalues(obs, act, params)
    else:
        fast_path = {"per_critic": objectives._per_critic_relu_mlp, "batched": objectives._batched_relu_mlp}[path]
        fast = fast_path(torch.cat([obs, act], -1), layers)
    loss._mlp_layers = None
    slow = loss._qvalues(obs, act, params)
    torch.testing.assert_close(fast, slow)
    for name in ("0", "4"):
        grads = [torch.autograd.grad(q.sum(), params["module", name, "weight"], retain_graph=True)[0] for q in (fast, slow)]
        torch.testing.assert_close(*grads)


def test_only_the_one_step_target_is_offered():
    from torchrl.objectives import ValueEstimators

    loss = make_loss()
    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9)
