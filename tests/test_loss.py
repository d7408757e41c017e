"""OSCARLoss against the paper's maths (Eq. 3, 8, 9) and TorchRL's SACLoss."""

import math

import pytest
import torch
from conftest import slow_conservative_term
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate

from oscar_torchrl import ConservativeLoss, OSCARLoss, SACNLoss, make_actor, make_critic

OBS, ACT, B, N = 4, 2, 12, 3
SPEC = Bounded(-1.0, 1.0, (ACT,))


def make_batch(
    seed=0,
    b=B,
    obs_key="observation",
    action_key="action",
    ood_key=("ood", "observation"),
    reward_key="reward",
):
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
    loss = OSCARLoss(
        make_actor(OBS, SPEC, (16, 16)), make_critic(OBS, ACT, (16, 16)), beta=beta, num_random=N, **kw
    )
    loss.make_value_estimator(gamma=0.9)
    return loss


def apart_targets_and_a_timeout(loss, data):
    """Target critics moved off the online ones (TorchRL clones them at construction) and one
    transition cut by a timeout (done, not terminated): a TD target built from the online critics,
    or one that stops bootstrapping at done rather than at terminated, then differs from Eq. 3's."""
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for param in loss.target_qvalue_network_params.values(True, True):
            param.add_(0.3 * torch.randn(param.shape, generator=g))
    data["next", "done"][1] = True
    assert not data["next", "terminated"][1]
    return data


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
        return {
            name.split(".")[0]
            for name, p in loss.named_parameters()
            if p.grad is not None and p.grad.abs().sum() > 0
        }

    assert touched("loss_qvalue") == {"qvalue_network_params"}
    assert touched("loss_conservative") == {"qvalue_network_params"}  # log-probs detached: no actor gradient
    assert touched("loss_actor") == {"actor_network_params"}
    assert touched("loss_alpha") == {"log_alpha"}


def make_sacn(seed=0, **kw):
    torch.manual_seed(seed)
    loss = SACNLoss(make_actor(OBS, SPEC, (16, 16)), make_critic(OBS, ACT, (16, 16)), **kw)
    loss.make_value_estimator(gamma=0.9)
    return loss


def beta_zero_beside_sacloss(alpha_init=1.0, name="oscar"):
    """OSCARLoss at beta = 0 (or SACNLoss) and TorchRL's SACLoss (l2, 3 critics) with the same parameters,
    each run on one batch from the same RNG state: (oscar, its output, sac, its output)."""
    oscar = (
        make_loss(beta=0.0, alpha_init=alpha_init) if name == "oscar" else make_sacn(alpha_init=alpha_init)
    )
    torch.manual_seed(0)
    sac = SACLoss(
        make_actor(OBS, SPEC, (16, 16)),
        make_critic(OBS, ACT, (16, 16)),
        num_qvalue_nets=3,
        loss_function="l2",
        alpha_init=alpha_init,
    )
    sac.make_value_estimator(gamma=0.9)
    for name in ("actor_network_params", "qvalue_network_params", "target_qvalue_network_params"):
        getattr(sac, name).data.copy_(getattr(oscar, name).data)
    batch = make_batch()
    torch.manual_seed(7)
    out = oscar(batch.clone())
    torch.manual_seed(7)
    return oscar, out, sac, sac(batch.clone())


def test_beta_zero_trains_as_sacn_step_after_step_with_ood_states_in_the_batch():
    """At beta = 0 no sample of Eq. 8 is drawn, so OSCARLoss trains exactly as SACNLoss: the same
    outputs on every one of several steps, not just the first, and no Eq. 8 diagnostic."""
    oscar, sacn = make_loss(beta=0.0), make_sacn()
    oscar.load_state_dict(sacn.state_dict(), strict=False)  # the same networks; OSCAR's extra buffer stays
    torch.manual_seed(11)
    runs = []
    for loss in (oscar, sacn):
        torch.manual_seed(11)
        runs.append([loss(make_batch(seed=step)) for step in range(3)])
    for out, ref in zip(*runs):
        assert not {"q_conservative", "q_gap", "conservative_term"} & set(out.keys())
        assert set(out.keys()) == set(ref.keys()) | {"loss_conservative"}
        for key in ref.keys():
            assert torch.equal(out[key], ref[key]), key


def test_a_leaf_may_set_its_attributes_after_super_init():
    """Nothing the base reads while it is built comes from a subclass: a leaf whose conservative states
    depend on an attribute it sets after ``super().__init__`` builds, and reads them."""

    class AtNamedStates(ConservativeLoss):
        def __init__(self, actor_network, qvalue_network, *, state_key="negatives", **kwargs):
            super().__init__(actor_network, qvalue_network, **kwargs)
            self.state_key = state_key

        @property
        def sample_state_keys(self):
            return [self.state_key]

        def conservative_inputs(self, batch):
            return self.inputs_at(batch, batch.get(self.state_key))

    loss = AtNamedStates(make_actor(OBS, SPEC, (16, 16)), make_critic(OBS, ACT, (16, 16)), num_random=N)
    loss.make_value_estimator(gamma=0.9)
    assert "negatives" in loss.in_keys
    batch = make_batch()
    with pytest.raises(KeyError, match=r"AtNamedStates \(beta=0.5\) needs the key\(s\) 'negatives'"):
        loss(batch)
    batch["negatives"] = batch["ood", "observation"]
    assert torch.isfinite(loss(batch)["loss_conservative"])


@pytest.mark.parametrize(
    "old, new",
    [
        ("conservative_state_keys", "sample_state_keys"),
        ("penalty_state_keys", "sample_state_keys"),
        ("penalty_samples", "conservative_samples"),
        ("critic_penalty", "critic_samples and critic_terms"),
    ],
)
def test_a_leaf_written_for_an_earlier_seam_is_refused_at_its_definition(old, new):
    """A method under a name the seam no longer calls would silently never run: refused instead."""
    with pytest.raises(TypeError, match=f"AtOldName.{old} is not read: the critic-loss seam names it {new}"):
        type("AtOldName", (ConservativeLoss,), {old: lambda self, *args: None})


def test_sacn_is_sac_with_n_critics_and_nothing_more():
    """CQL's options live in the conservative layer: SACNLoss takes no max_q_backup or num_random and
    has no behaviour-cloning loss; OSCARLoss has all three."""
    for option in ({"max_q_backup": True}, {"num_random": 4}):
        with pytest.raises(TypeError):
            make_sacn(**option)
    assert not hasattr(make_sacn(), "actor_bc_loss") and hasattr(make_loss(), "actor_bc_loss")


@pytest.mark.parametrize("name", ["oscar", "sacn"])
def test_beta_zero_is_exactly_sac_with_three_critics(name):
    _, out, _, ref = beta_zero_beside_sacloss(name=name)
    if name == "oscar":
        assert out["loss_conservative"] == 0
    else:
        assert not any(k in out.keys() for k in ("loss_conservative", "q_conservative", "q_gap"))
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy", "alpha"):
        torch.testing.assert_close(out[key], ref[key], msg=key)


def slow_eq8(loss, data, uniform_action, policy_action, policy_log_prob):
    """Eq. 8 per critic at the OOD states: N uniform actions (U(a) = 1/2^|A| on [-1, 1]^|A|), N policy ones."""
    log_u = torch.full(policy_log_prob.shape, -ACT * math.log(2.0))
    samples = [(uniform_action, log_u), (policy_action, policy_log_prob)]
    return slow_conservative_term(loss, data, data["ood", "observation"], samples)


def test_conservative_term_matches_a_slow_reference_of_eq8():
    loss = make_loss(beta=0.7)
    data = make_batch(seed=3)
    torch.manual_seed(11)
    out = loss(data.clone())
    # replay the forward's random draws: the TD target's next actions, then Eq. 8's samples
    torch.manual_seed(11)
    loss.td_target(data.clone())
    inputs = loss.conservative_inputs(data)
    uniform_action, policy_action, _ = loss.uniform_and_policy_actions(inputs)
    with torch.no_grad():  # log pi of each policy action, from the actor's own distribution at s
        policy_log_prob = loss.policy_distribution(inputs).log_prob(policy_action)
    reference = slow_eq8(loss, data, uniform_action, policy_action, policy_log_prob)
    torch.testing.assert_close(out["loss_conservative"].double(), 0.7 * reference.sum(), rtol=1e-5, atol=1e-5)
    # the sub-loss on its own, on its own draws, takes the same path
    torch.manual_seed(12)
    conservative, _ = loss.conservative_loss(data.clone())
    torch.manual_seed(12)
    alone = slow_eq8(loss, data, *loss.uniform_and_policy_actions(loss.conservative_inputs(data)))
    torch.testing.assert_close(conservative.double(), 0.7 * alone.sum(), rtol=1e-5, atol=1e-5)


def test_q_conservative_is_q_at_the_ood_states_with_the_policy_samples():
    loss = make_loss(beta=0.7)
    data = make_batch(seed=3)
    torch.manual_seed(11)
    out = loss(data.clone())
    torch.manual_seed(11)  # replay: the TD target's draws, then Eq. 8's
    loss.td_target(data.clone())
    inputs = loss.conservative_inputs(data)
    _, policy_action, _ = loss.uniform_and_policy_actions(inputs)
    q = loss.critic_values(inputs, policy_action)  # (K, N, B)
    assert q.shape == (3, N, B)
    torch.testing.assert_close(out["q_conservative"], q.mean().detach())
    torch.testing.assert_close(out["q_gap"], out["q_data"] - out["q_conservative"])


def test_uniform_samples_cover_the_action_box_and_policy_samples_are_the_actors():
    loss = make_loss(action_spec=Bounded(torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 0.5]), (ACT,)))
    torch.manual_seed(0)
    uniform, policy, log_prob = loss.uniform_and_policy_actions(
        TensorDict({"observation": torch.randn(500, OBS)}, [500])
    )
    assert uniform.shape == policy.shape == (N, 500, ACT) and log_prob.shape == (N, 500)
    assert uniform[..., 0].min() >= -2 and uniform[..., 0].max() <= 2 and uniform[..., 0].std() > 1
    assert uniform[..., 1].min() >= 0 and uniform[..., 1].max() <= 0.5
    torch.testing.assert_close(loss.uniform_log_prob, -torch.tensor(4.0 * 0.5).log())
    assert not policy.requires_grad and not log_prob.requires_grad


@pytest.mark.parametrize("deterministic_backup", [False, True])
def test_td_target_is_the_soft_backup_from_the_min_target_critic(deterministic_backup):
    loss = make_loss(deterministic_backup=deterministic_backup)
    data = apart_targets_and_a_timeout(loss, make_batch())
    torch.manual_seed(5)
    target = loss.td_target(data)
    torch.manual_seed(5)
    next_inputs = loss.state_inputs(data["next"])
    action, log_prob = loss.policy_sample(next_inputs)

    def backup(params, stop):
        q_next = loss.critic_values(next_inputs, action, params).min(0)[0]
        v_next = q_next if deterministic_backup else q_next - loss.alpha * log_prob
        return (data["next", "reward"].squeeze(-1) + 0.9 * (~stop).float().squeeze(-1) * v_next).detach()

    terminated, done = data["next", "terminated"], data["next", "done"]
    torch.testing.assert_close(target, backup(loss.target_qvalue_network_params, terminated))
    # the checks bite: the online critics, or a stop at the timeout, give another target
    assert not torch.allclose(target, backup(loss.qvalue_network_params, terminated))
    assert not torch.allclose(target, backup(loss.target_qvalue_network_params, done))


def test_set_keys_renames_are_honoured():
    batch_default = make_batch()
    renamed = make_batch(obs_key="obs", action_key="act", ood_key=("perturbed", "obs"), reward_key="rew")
    torch.manual_seed(0)
    actor = make_actor(OBS, SPEC, (16, 16), observation_key="obs")
    loss = OSCARLoss(
        actor,
        make_critic(OBS, ACT, (16, 16), observation_key="obs", action_key="act"),
        beta=0.5,
        num_random=N,
    )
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


def test_diagnostics_are_detached():
    out = make_loss()(make_batch())
    for key in ("alpha", "entropy", "q_data", "q_conservative", "q_gap", "conservative_term", "td_error"):
        assert not out[key].requires_grad, key
    torch.testing.assert_close(out["q_gap"], out["q_data"] - out["q_conservative"])


@pytest.mark.parametrize("batch_shape", [(B,), (3, 4)])
def test_reduction_none_gives_every_loss_per_transition_and_averages_to_the_mean(batch_shape):
    """Row i of Eq. 8 is the logsumexp at the i-th OOD state minus Q at the i-th pair: its mean is Eq. 8."""
    data = make_batch().reshape(batch_shape)
    per_sample = make_loss(reduction="none", scalar_output_mode="non_tensor")
    mean = make_loss(reduction="mean")
    summed = make_loss(reduction="sum")
    outs = {}
    for name, loss in (("none", per_sample), ("mean", mean), ("sum", summed)):
        torch.manual_seed(3)
        outs[name] = loss(data.clone())
    for key in ("loss_qvalue", "loss_conservative", "loss_actor", "loss_alpha"):
        assert outs["none"][key].shape == batch_shape, key
        torch.testing.assert_close(outs["none"][key].mean(), outs["mean"][key], msg=key)
        torch.testing.assert_close(outs["none"][key].sum(), outs["sum"][key], msg=key)
    assert outs["none"].batch_size == batch_shape
    torch.testing.assert_close(outs["none"]["q_data"], outs["mean"]["q_data"])  # a non-tensor entry


def test_reduction_none_row_i_is_eq8_at_the_ith_ood_state_and_the_ith_pair():
    """Against the slow reference of Eq. 8 on the one-row batch (s_i, a_i) with OOD state i."""
    loss = make_loss(reduction="none", scalar_output_mode="exclude")
    data = make_batch()
    torch.manual_seed(5)
    rows, _ = loss.conservative_loss(data)
    torch.manual_seed(5)
    uniform, policy, policy_log_prob = loss.uniform_and_policy_actions(loss.conservative_inputs(data))
    for i in (0, 5, B - 1):
        column = slice(i, i + 1)
        eq8 = slow_eq8(loss, data[column], uniform[:, column], policy[:, column], policy_log_prob[:, column])
        torch.testing.assert_close(rows[i].double(), 0.5 * eq8.sum(), rtol=1e-4, atol=1e-4)


def test_reduction_none_with_more_ood_states_than_transitions_is_one_line():
    data = make_batch()
    data["ood", "observation"] = torch.randn(B, 2, OBS)  # two OOD states per transition
    make_loss(reduction="mean")(data.clone())  # Eq. 8's means need no pairing
    with pytest.raises(ValueError, match=f"the batch has {B} transitions and {2 * B} OOD states"):
        make_loss(reduction="none", scalar_output_mode="exclude")(data)


def test_beta_positive_without_ood_states_is_a_clear_error():
    loss = make_loss()
    data = make_batch()
    del data["ood"]
    with pytest.raises(KeyError, match=r"needs the key\(s\) \('ood', 'observation'\)"):
        loss(data)


@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_beta_zero_costs_what_sacn_costs(reduction, monkeypatch):
    """At beta = 0 the critics are evaluated on the pairs alone, in the same calls as SACNLoss's, and
    the random stream moves as SACNLoss's does; ``loss_conservative`` is a zero without gradient."""
    evaluated = []
    original = SACNLoss.critic_values

    def recorded(self, inputs, action, params=None):
        evaluated[-1].append(tuple(action.shape[:-1]))
        return original(self, inputs, action, params)

    monkeypatch.setattr(SACNLoss, "critic_values", recorded)
    streams, outs = [], []
    for loss in (make_loss(beta=0.0, reduction=reduction), make_sacn(reduction=reduction)):
        evaluated.append([])
        torch.manual_seed(3)
        outs.append(loss(make_batch()))
        streams.append(torch.get_rng_state())
    assert evaluated[0] == evaluated[1] and (B,) in evaluated[0]  # the pairs, no sample beside them
    assert torch.equal(*streams)
    zero = outs[0]["loss_conservative"]
    assert not zero.requires_grad and torch.equal(zero, torch.zeros_like(zero))
    assert zero.shape == ((B,) if reduction == "none" else ())
    at_one = make_loss(beta=1.0)(make_batch())
    torch.testing.assert_close(at_one["loss_conservative"], 3 * at_one["conservative_term"])
    data = make_batch()
    del data["ood"]
    with pytest.raises(KeyError, match=r"needs the key\(s\) \('ood', 'observation'\)"):
        make_loss(beta=0.0)(data)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"beta": -1}, "beta"),
        ({"num_random": 0}, "num_random"),
        ({"loss_function": "huber"}, "loss_function"),
        ({"beta": 0, "with_lagrange": True}, "with_lagrange .* needs beta > 0"),
        ({"reduction": "avg"}, "reduction"),
        ({"reduction": "none", "scalar_output_mode": "drop"}, "scalar_output_mode"),
    ],
)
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

    net = torch.nn.Sequential(
        MLP(in_features=OBS, out_features=2 * ACT, num_cells=[8]), NormalParamExtractor()
    )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=SPEC,
        distribution_class=TanhNormal,
        return_log_prob=True,
    )
    critic = ValueOperator(
        MLP(in_features=OBS + ACT, out_features=1, num_cells=[8]), in_keys=["observation", "action"]
    )
    loss = OSCARLoss(actor, critic, num_qvalue_nets=2)
    loss.make_value_estimator(gamma=0.99)
    out = loss(make_batch())
    assert torch.isfinite(total(out))


def test_only_the_one_step_target_is_offered():
    from torchrl.objectives import ValueEstimators

    loss = make_loss()
    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9)


# ---- composing OSCARLoss into a user's pipeline -------------------------------------------------


def goal_modules(goal_dim=3):
    """An actor and a critic that also read a "goal", as a goal-conditioned pipeline builds them."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

    params = TensorDictSequential(
        TensorDictModule(
            MLP(in_features=OBS + goal_dim, out_features=2 * ACT, num_cells=[16]),
            in_keys=["observation", "goal"],
            out_keys=["param"],
        ),
        TensorDictModule(NormalParamExtractor(), in_keys=["param"], out_keys=["loc", "scale"]),
    )
    actor = ProbabilisticActor(params, in_keys=["loc", "scale"], spec=SPEC, distribution_class=TanhNormal)
    critic = ValueOperator(
        MLP(in_features=OBS + goal_dim + ACT, out_features=1, num_cells=[16], activation_class=torch.nn.ReLU),
        in_keys=["observation", "goal", "action"],
    )
    return actor, critic


def goal_batch(seed=0, goal_dim=3):
    data = make_batch(seed)
    goal = torch.randn(B, goal_dim, generator=torch.Generator().manual_seed(seed + 100))
    data["goal"] = goal
    data["next", "goal"] = goal
    return data


def test_a_goal_conditioned_actor_and_critic_train_and_ood_states_keep_their_goal():
    torch.manual_seed(0)
    actor, critic = goal_modules()
    loss = OSCARLoss(actor, critic, num_random=N)
    loss.make_value_estimator(gamma=0.9)
    assert "goal" in loss.in_keys and ("next", "goal") in loss.in_keys
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    for step in range(3):
        out = loss(goal_batch(step))
        optimizer.zero_grad()
        total(out).backward()
        optimizer.step()
        assert torch.isfinite(total(out))
    # Eq. 8's inputs: the OOD state replaces the observation, the row's goal stays
    data = goal_batch(5)
    inputs = loss.conservative_inputs(data)
    torch.testing.assert_close(inputs["observation"], data["ood", "observation"])
    torch.testing.assert_close(inputs["goal"], data["goal"])
    # and the loss depends on the goal
    torch.manual_seed(1)
    a = loss(data.clone())["loss_conservative"]
    shifted = data.clone()
    shifted["goal"] = shifted["goal"] + 1
    torch.manual_seed(1)
    assert not torch.allclose(a, loss(shifted)["loss_conservative"])


@pytest.mark.parametrize(
    "spec",
    [
        "OneHot(4)",
        "Categorical(4)",
        "MultiOneHot([2, 3])",
        "Binary(3)",
        "Bounded(0, 3, (1,), dtype=torch.int64)",
    ],
)
def test_discrete_action_specs_are_refused_with_one_message(spec):
    from torchrl.data import Binary, Categorical, MultiOneHot, OneHot  # noqa: F401 (used by eval)

    with pytest.raises(ValueError, match="OSCARLoss is for continuous actions only") as err:
        OSCARLoss(make_actor(OBS, SPEC, (8,)), make_critic(OBS, ACT, (8,)), action_spec=eval(spec))
    assert "\n" not in str(err.value)


def test_a_discrete_policy_behind_a_bounded_spec_is_refused():
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MLP, OneHotCategorical, ProbabilisticActor

    actor = ProbabilisticActor(
        TensorDictModule(
            MLP(in_features=OBS, out_features=4, num_cells=[8]), in_keys=["observation"], out_keys=["logits"]
        ),
        in_keys=["logits"],
        distribution_class=OneHotCategorical,
    )
    with pytest.raises(
        ValueError, match="continuous actions only: the actor's distribution is OneHotCategorical"
    ):
        OSCARLoss(actor, make_critic(OBS, 4, (8,)), action_spec=Bounded(0.0, 1.0, (4,)))


def test_renamed_keys_without_set_keys_name_every_missing_key_and_the_fix():
    loss = make_loss()
    renamed = make_batch(obs_key="obs", action_key="act", ood_key=("perturbed", "obs"))
    with pytest.raises(KeyError) as err:
        loss(renamed)
    message = str(err.value)
    for key in ("'observation'", "'action'", "('next', 'observation')", "('ood', 'observation')"):
        assert key in message, key
    assert "loss.set_keys(observation=<your key>, action=<your key>, ood_observation=<your key>)" in message
    # with the OOD key present but the others renamed, the same kind of message (no AttributeError)
    partly = make_batch(obs_key="obs")
    with pytest.raises(KeyError, match=r"needs the key\(s\) 'observation', \('next', 'observation'\)"):
        loss(partly)


@pytest.mark.parametrize("make", [make_loss, make_sacn])
def test_forward_checks_the_batch_once_and_each_sub_loss_checks_its_own(make, monkeypatch):
    loss = make()
    calls = []
    check = loss.check_batch
    monkeypatch.setattr(loss, "check_batch", lambda td, keys=None: calls.append(keys) or check(td, keys))
    loss(make_batch())
    assert calls == [None]  # forward: once, for in_keys
    loss.actor_loss(make_batch())
    loss.qvalue_loss(make_batch())
    assert len(calls) == 3 and all(keys is not None for keys in calls[1:])
    renamed = make_batch(obs_key="obs")
    with pytest.raises(KeyError, match="'observation'"):
        loss.actor_loss(renamed)


def test_sub_losses_return_loss_and_metadata_and_forward_is_their_assembly():
    loss = make_loss()
    data = make_batch(seed=2)
    torch.manual_seed(3)
    out = loss(data.clone())
    torch.manual_seed(3)
    loss_qvalue, q_meta = loss.qvalue_loss(data.clone())
    loss_conservative, c_meta = loss.conservative_loss(data.clone())
    loss_actor, a_meta = loss.actor_loss(data.clone())
    loss_alpha, alpha_meta = loss.alpha_loss(a_meta)
    for value, key in (
        (loss_qvalue, "loss_qvalue"),
        (loss_conservative, "loss_conservative"),
        (loss_actor, "loss_actor"),
        (loss_alpha, "loss_alpha"),
    ):
        torch.testing.assert_close(value, out[key], msg=key)
    torch.testing.assert_close(loss_qvalue + loss_conservative + loss_actor + loss_alpha, total(out))
    assert (
        set(q_meta) >= {"td_error", "q_data"}
        and "q_conservative" in c_meta
        and "entropy" in a_meta
        and alpha_meta == {}
    )
    torch.testing.assert_close(c_meta["q_conservative"], out["q_conservative"])
    # the actor alone: a delayed policy update touches only the actor's parameters
    loss.zero_grad(set_to_none=True)
    loss.actor_loss(data)[0].backward()
    touched = {name.split(".")[0] for name, p in loss.named_parameters() if p.grad is not None}
    assert touched == {"actor_network_params"}
    # alpha_loss on a plain batch draws log pi itself
    assert loss.alpha_loss(data)[0].shape == ()


def test_dtype_and_dim_errors_are_one_line_naming_the_key_and_the_fix():
    loss = make_loss()
    data = make_batch().double()
    with pytest.raises(
        TypeError, match=r"'observation' is torch.float64 but the networks are torch.float32: cast the data"
    ) as err:
        loss(data)
    assert "\n" not in str(err.value)
    wrong_dim = make_batch()
    wrong_dim["observation"] = torch.randn(B, OBS + 1)
    with pytest.raises(ValueError, match=r"'next', 'observation'\) has dim 4 but 'observation' has dim 5"):
        loss(wrong_dim)
    everywhere = TensorDict(
        {
            key: torch.randn(B, OBS + 1) if value.shape[-1] == OBS else value
            for key, value in make_batch().items(True, True)
        },
        [B],
    )
    with pytest.raises(
        ValueError,
        match=r"first layer takes 6 \('observation' has dim 5\): build the networks for this state dim",
    ):
        loss(everywhere)
    wrong_action = make_batch()
    wrong_action["action"] = torch.rand(B, ACT + 1)
    with pytest.raises(ValueError, match="'action' has dim 3 but the action spec has dim 2"):
        loss(wrong_action)


def test_ood_states_are_checked_like_the_observation_at_every_beta():
    loss = make_loss(beta=0.0)
    assert ("ood", "observation") in loss.in_keys  # the loss's keys do not depend on its weight
    wrong_dim = make_batch()
    wrong_dim["ood", "observation"] = torch.randn(B, OBS + 1)
    with pytest.raises(ValueError, match=r"\('ood', 'observation'\) has dim 5 but 'observation' has dim 4"):
        loss(wrong_dim)
    wrong_dtype = make_batch()
    wrong_dtype["ood", "observation"] = wrong_dtype["ood", "observation"].double()
    with pytest.raises(TypeError, match=r"\('ood', 'observation'\) is torch.float64 but the networks"):
        loss(wrong_dtype)
    with pytest.raises(KeyError, match=r"needs the key\(s\) \('ood', 'observation'\)"):
        loss(make_batch().exclude("ood"))


def test_priorities_reach_a_multi_dimensional_caller():
    """Each transition's priority lands at its own index of a (3, 4) batch, as in the flat batch."""
    loss = make_loss()
    flat = make_batch(b=12)
    torch.manual_seed(0)
    loss(flat)
    data = make_batch(b=12).reshape(3, 4)
    torch.manual_seed(0)
    loss(data)
    assert data["td_error"].shape == (3, 4) and (data["td_error"] > 0).all()
    assert flat["td_error"].unique().numel() == 12  # a misplaced row would show
    torch.testing.assert_close(data["td_error"].reshape(-1), flat["td_error"])


@pytest.mark.parametrize("name", ["oscar", "sacn"])
def test_beta_zero_has_sacloss_gradients_at_a_temperature_other_than_one(name):
    """Every term's gradient, not only its value, matches SACLoss's at alpha = 0.5: a flipped sign fails."""
    oscar, out, sac, ref = beta_zero_beside_sacloss(alpha_init=0.5, name=name)
    for term in ("loss_qvalue", "loss_actor", "loss_alpha"):
        torch.testing.assert_close(out[term], ref[term], msg=term)
        grads = []
        for loss, result in ((oscar, out), (sac, ref)):
            loss.zero_grad(set_to_none=True)
            result[term].backward(retain_graph=True)
            grads.append(
                {
                    name: p.grad.clone()
                    for name, p in loss.named_parameters()
                    if p.grad is not None and not name.startswith("target")
                }
            )
        assert grads[0].keys() == grads[1].keys() and grads[0], term
        for name in grads[0]:
            torch.testing.assert_close(grads[0][name], grads[1][name], msg=f"{term}: {name}")


@pytest.mark.parametrize("target_entropy, rises", [(10.0, True), (-100.0, False)])
def test_the_temperature_rises_when_the_entropy_is_below_its_target(target_entropy, rises):
    """SAC's temperature loss, -log alpha (log pi + H_target): descent raises alpha while H < H_target."""
    loss = make_loss(alpha_init=0.5, target_entropy=target_entropy)
    optimizer = torch.optim.SGD([loss.log_alpha], lr=0.1)
    before = loss.log_alpha.item()
    loss(make_batch())["loss_alpha"].backward()
    optimizer.step()
    assert (loss.log_alpha.item() > before) == rises


def frozen_critics_lagrange(thresh):
    loss = make_loss(beta=1.0, with_lagrange=True, lagrange_thresh=thresh)
    optimizer = torch.optim.Adam([loss.log_alpha_prime], lr=0.05)
    data = make_batch()
    for _ in range(20):
        out = loss(data.clone())
        optimizer.zero_grad()
        out["loss_alpha_prime"].backward()
        optimizer.step()
    return out


def test_the_lagrange_multiplier_grows_above_the_threshold_and_shrinks_below_it():
    term = float(make_loss(beta=1.0)(make_batch())["conservative_term"])
    above, below = frozen_critics_lagrange(term - 5.0), frozen_critics_lagrange(term + 5.0)
    assert above["alpha_prime"] > 2.0 and below["alpha_prime"] < 0.5


def test_the_lagrange_multiplier_tracks_the_conservative_term_against_its_threshold():
    """Dual gradient descent on a fixed batch: each step moves log alpha' up while that step's Eq. 8
    (``conservative_term``) is above lagrange_thresh and down once it is below, so the weight that
    pushed Eq. 8 under the threshold is then released."""
    torch.manual_seed(0)
    loss = make_loss(beta=1.0, with_lagrange=True)
    data = make_batch()
    loss.lagrange_thresh = float(loss(data.clone())["conservative_term"]) - 1.0
    critic_opt = torch.optim.Adam(list(loss.qvalue_network_params.values(True, True)), lr=3e-3)
    dual_opt = torch.optim.SGD([loss.log_alpha_prime], lr=0.01)
    signs, alphas = [], []
    for _ in range(150):
        out = loss(data.clone())
        before = loss.log_alpha_prime.item()
        critic_opt.zero_grad()
        dual_opt.zero_grad()
        (out["loss_qvalue"] + out["loss_conservative"] + out["loss_alpha_prime"]).backward()
        critic_opt.step()
        dual_opt.step()
        gap = float(out["conservative_term"]) - loss.lagrange_thresh
        assert (loss.log_alpha_prime.item() - before > 0) == (gap > 0), gap
        signs.append(gap > 0)
        alphas.append(loss.alpha_prime.item())
    assert signs[0] and not signs[-1]  # Eq. 8 started above the threshold and was pushed below it
    assert alphas[-1] < max(alphas)  # and the multiplier came down from its peak


def test_with_lagrange_the_conservative_term_is_weighted_by_the_detached_multiplier():
    loss = make_loss(beta=2.0, with_lagrange=True, lagrange_thresh=0.5)
    with torch.no_grad():
        loss.log_alpha_prime.fill_(math.log(3.0))
    data = make_batch()
    torch.manual_seed(1)
    out = loss(data.clone())
    plain = make_loss(beta=1.0)
    plain.load_state_dict(loss.state_dict(), strict=False)
    torch.manual_seed(1)
    eq8_sum = plain(data.clone())["loss_conservative"]  # sum over the 3 critics of Eq. 8
    torch.testing.assert_close(out["loss_conservative"], 2.0 * 3.0 * (eq8_sum - 3 * 0.5))
    torch.testing.assert_close(out["loss_alpha_prime"], -3.0 * (eq8_sum / 3 - 0.5), rtol=1e-5, atol=1e-5)
    loss.zero_grad()
    out["loss_conservative"].backward(retain_graph=True)
    assert loss.log_alpha_prime.grad is None or loss.log_alpha_prime.grad == 0


def test_max_q_backup_is_the_min_over_critics_of_the_max_over_policy_actions():
    loss = make_loss(max_q_backup=True)
    data = apart_targets_and_a_timeout(loss, make_batch())
    torch.manual_seed(3)
    target = loss.td_target(data)
    torch.manual_seed(3)
    next_inputs = loss.state_inputs(data["next"])
    actions, _ = loss.policy_sample(next_inputs, (N,))
    rows = []
    for i in range(B):
        per_critic = []
        for k in range(3):
            q = [
                loss.critic_values(
                    next_inputs[i : i + 1], actions[j, i : i + 1], loss.target_qvalue_network_params
                )[k]
                for j in range(N)
            ]
            per_critic.append(torch.stack(q).max())
        rows.append(torch.stack(per_critic).min())
    not_terminal = (~data["next", "terminated"]).float().squeeze(-1)
    expected = data["next", "reward"].squeeze(-1) + 0.9 * not_terminal * torch.stack(rows)
    torch.testing.assert_close(target, expected.detach())


def test_actor_bc_loss_is_the_entropy_term_minus_the_datas_log_likelihood():
    loss = make_loss(alpha_init=0.5)
    data = make_batch()
    data["action"][0] = 1.0  # on the box's edge: clipped inside, so the log-density is finite
    torch.manual_seed(2)
    bc, metadata = loss.actor_bc_loss(data)
    torch.manual_seed(2)
    inputs = loss.state_inputs(data)
    _, log_prob = loss.policy_sample(inputs)
    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(inputs.copy())
    data_log_prob = dist.log_prob(data["action"].clamp(-1 + 2e-6, 1 - 2e-6))
    torch.testing.assert_close(bc, (0.5 * log_prob - data_log_prob).mean(), rtol=1e-4, atol=1e-4)
    assert torch.isfinite(bc)
    bc.backward()
    assert all(
        p.grad is None for name, p in loss.named_parameters() if not name.startswith("actor_network_params")
    )


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"beta": math.inf}, "beta must be finite and >= 0, got inf"),
        ({"beta": math.nan}, "beta must be finite and >= 0, got nan"),
        ({"with_lagrange": True, "lagrange_thresh": math.nan}, "lagrange_thresh must be finite, got nan"),
        ({"alpha_init": math.inf}, "alpha_init must be finite and > 0, got inf"),
        ({"alpha_init": 0.0}, "alpha_init must be finite and > 0, got 0.0"),
    ],
)
def test_non_finite_weights_are_refused_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        OSCARLoss(make_actor(OBS, SPEC, (8,)), make_critic(OBS, ACT, (8,)), **kwargs)
    assert "\n" not in str(err.value)
