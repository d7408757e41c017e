"""TorchRL's GymEnv (Gymnasium MuJoCo) for evaluation and data collection, and policy evaluation."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, DoubleToFloat, EnvBase, GymEnv, ObservationNorm, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oscar_torchrl.tasks import ENVIRONMENTS

__all__ = ["gym_id", "make_env", "deterministic_rollouts", "stochastic_rollouts", "evaluate_policy"]


def gym_id(env_name: str) -> str:
    """The Gymnasium env a D4RL env is evaluated in (the trainer's ``env.gym_id`` default)."""
    if env_name not in ENVIRONMENTS:
        raise KeyError(
            f"no Gymnasium env known for {env_name!r}; known: {', '.join(ENVIRONMENTS)} (or set env.gym_id)"
        )
    return ENVIRONMENTS[env_name].gym_id


def make_env(
    gym_id: str,
    *,
    state_mean: torch.Tensor | None = None,
    state_std: torch.Tensor | None = None,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> EnvBase:
    """GymEnv(gym_id) with float32 observations, standardized like the dataset when asked: the
    trainer's evaluation env and the collector's (tools/collect.py).

    With ``state_mean``/``state_std`` the observation becomes (s - mean) / std,
    the same transform the trainer applied to the dataset. With ``seed`` the env is seeded.
    """
    transforms = [DoubleToFloat()]
    if state_mean is not None:
        transforms.append(
            ObservationNorm(
                loc=state_mean.float(), scale=state_std.float(), in_keys=["observation"], standard_normal=True
            )
        )
    env = TransformedEnv(GymEnv(gym_id, device=device), Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env


@torch.no_grad()
def _rollouts(actor, env: EnvBase, episodes: int, exploration: ExplorationType, max_steps: int, seed: int):
    env.set_seed(seed)
    with set_exploration_type(exploration):
        return [
            env.rollout(max_steps, actor, break_when_any_done=True, auto_cast_to_device=True)
            for _ in range(episodes)
        ]


def deterministic_rollouts(
    actor: TensorDictModuleBase, env: EnvBase, episodes: int, *, max_steps: int = 1000, seed: int = 0
) -> list[TensorDictBase]:
    """``episodes`` episodes of the deterministic policy, one rollout TensorDict each.

    Each episode runs to its own end (termination or the env's time limit), at
    most ``max_steps`` steps. The env is seeded with ``seed`` first, so the same
    policy gives the same episodes.
    """
    return _rollouts(actor, env, episodes, ExplorationType.DETERMINISTIC, max_steps, seed)


def stochastic_rollouts(
    actor: TensorDictModuleBase, env: EnvBase, episodes: int, *, max_steps: int = 1000, seed: int = 0
) -> list[TensorDictBase]:
    """``episodes`` episodes of the stochastic policy (actions sampled), as :func:`deterministic_rollouts`.

    The actions are drawn from torch's RNG seeded with ``seed`` inside ``torch.random.fork_rng``,
    which restores the CPU's and every CUDA device's generator after (``manual_seed`` reseeds them
    all), so the same policy gives the same episodes and the caller's random stream is left as it was.
    """
    with torch.random.fork_rng(devices=list(range(torch.cuda.device_count()))):
        torch.manual_seed(seed)
        return _rollouts(actor, env, episodes, ExplorationType.RANDOM, max_steps, seed)


def evaluate_policy(
    actor: TensorDictModuleBase, env: EnvBase, episodes: int, *, max_steps: int = 1000, seed: int = 0
) -> list[float]:
    """Undiscounted returns of :func:`deterministic_rollouts`' episodes."""
    rollouts = deterministic_rollouts(actor, env, episodes, max_steps=max_steps, seed=seed)
    return [rollout.get(("next", "reward")).sum().item() for rollout in rollouts]
