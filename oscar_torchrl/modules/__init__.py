"""The networks: the actor and critic factories (Table A1) and the critic ensemble."""

from oscar_torchrl.modules.actor_critic import make_actor, make_critic
from oscar_torchrl.modules.ensemble import CriticEnsemble

__all__ = ["CriticEnsemble", "make_actor", "make_critic"]
