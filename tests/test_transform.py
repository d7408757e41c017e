"""OODStateTransform: on TensorDicts, in replay buffers and in environments."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from oscar_torchrl import OODStateTransform, StateVAE


def test_any_batch_shape_writes_states_at_distance_alpha():
    t = OODStateTransform(StateVAE(6), alpha=0.03)
    for shape in ([], [7], [2, 3, 4]):
        td = t(TensorDict({"observation": torch.randn(*shape, 6)}, shape))
        distance = (td["ood", "observation"] - td["observation"]).norm(dim=-1)
        torch.testing.assert_close(distance, torch.full(shape, 0.03))


def test_isotropic_direction_draws_the_same_distance_and_anywhere():
    vae, obs = StateVAE(6), torch.randn(500, 6)
    transforms = {
        direction: OODStateTransform(
            vae, alpha=0.1, generator=torch.Generator().manual_seed(0), direction=direction
        )
        for direction in ("null_space", "isotropic")
    }
    ood = {
        name: t(TensorDict({"observation": obs}, [500]))["ood", "observation"]
        for name, t in transforms.items()
    }
    for states in ood.values():
        torch.testing.assert_close((states - obs).norm(dim=-1), torch.full((500,), 0.1))
    # isotropic directions have a tangent part: they are not the null space's
    jac_t = torch.func.vmap(torch.func.jacfwd(vae.decode))(vae.encode(obs)[0]).transpose(1, 2)
    tangent = {
        name: (jac_t @ (states - obs).unsqueeze(-1)).abs().max().item() for name, states in ood.items()
    }
    assert tangent["null_space"] < 1e-6 < 1e-3 < tangent["isotropic"]
    assert "direction='isotropic'" in repr(transforms["isotropic"])
    with pytest.raises(ValueError, match="direction must be one of null_space, isotropic"):
        OODStateTransform(vae, direction="tangent")


def test_in_place_replacement():
    obs = torch.randn(10, 6)
    t = OODStateTransform(StateVAE(6), alpha=0.1, out_keys=["observation"])
    td = t(TensorDict({"observation": obs.clone()}, [10]))
    assert ("ood", "observation") not in td.keys(include_nested=True)
    torch.testing.assert_close((td["observation"] - obs).norm(dim=-1), torch.full((10,), 0.1))


def test_generator_makes_it_reproducible_and_global_rng_is_used_otherwise():
    vae = StateVAE(6)
    obs = torch.randn(20, 6)

    def run(**kw):
        return OODStateTransform(vae, **kw)(TensorDict({"observation": obs}, [20]))["ood", "observation"]

    assert torch.equal(
        run(generator=torch.Generator().manual_seed(0)), run(generator=torch.Generator().manual_seed(0))
    )
    torch.manual_seed(1)
    a = run()
    torch.manual_seed(1)
    b = run()
    assert torch.equal(a, b)
    assert not torch.equal(a, run())


def test_vae_is_frozen():
    vae = StateVAE(6).train()
    t = OODStateTransform(vae)
    t.train()
    assert not t.vae.training
    assert all(not p.requires_grad for p in t.vae.parameters())
    obs = torch.randn(4, 6, requires_grad=True)
    out = t(TensorDict({"observation": obs}, [4]))
    assert not out["ood", "observation"].requires_grad


def test_appended_to_a_replay_buffer_every_batch_carries_ood_states():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=16)
    rb.extend(TensorDict({"observation": torch.randn(100, 6)}, [100]))
    rb.append_transform(OODStateTransform(StateVAE(6), alpha=0.01))
    for _ in range(3):
        batch = rb.sample()
        torch.testing.assert_close(
            (batch["ood", "observation"] - batch["observation"]).norm(dim=-1), torch.full((16,), 0.01)
        )


@pytest.mark.parametrize("out_keys", [[("ood", "observation")], ["observation"]])
def test_inside_a_transformed_env(out_keys):
    from torchrl.envs import GymEnv, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    env = TransformedEnv(GymEnv("Hopper-v5"), OODStateTransform(StateVAE(11), alpha=0.01, out_keys=out_keys))
    check_env_specs(env)
    rollout = env.rollout(5)
    assert rollout[out_keys[0]].shape == (5, 11)
    if out_keys[0] != "observation":
        distance = (rollout["ood", "observation"] - rollout["observation"]).norm(dim=-1)
        torch.testing.assert_close(distance, torch.full((5,), 0.01, dtype=distance.dtype))
    env.close()


def test_states_that_do_not_fit_the_vae_get_one_line_naming_the_key_and_the_fix():
    from oscar_torchrl import decoder_jacobian, perturb_states

    vae = StateVAE(6)
    transform = OODStateTransform(vae)
    cases = [
        (
            lambda: transform(TensorDict({"observation": torch.ones(3, 6, dtype=torch.int64)}, [3])),
            TypeError,
            "OODStateTransform, key 'observation': states are torch.int64; OOD states need floating-point states",
        ),
        (
            lambda: transform(TensorDict({"observation": torch.ones(3, 5)}, [3])),
            ValueError,
            "OODStateTransform, key 'observation': states have dim 5 but the VAE was fitted on 6-dim states",
        ),
        (
            lambda: decoder_jacobian(vae, torch.randn(3, 6, dtype=torch.float64)),
            TypeError,
            "decoder_jacobian: states are torch.float64 but the VAE is torch.float32: pass states.to(torch.float32)",
        ),
        (
            lambda: perturb_states(vae, torch.randn(3, 17), 0.01),
            ValueError,
            "perturb_states: states have dim 17 but the VAE was fitted on 6-dim states",
        ),
    ]
    for call, error, message in cases:
        with pytest.raises(error) as err:
            call()
        assert str(err.value).startswith(message) and "\n" not in str(err.value)
    # float64 states are fine for perturb_states: the Jacobian in float32, the result in float64
    ood = perturb_states(vae, torch.randn(3, 6, dtype=torch.float64), 0.01)
    assert ood.dtype == torch.float64
