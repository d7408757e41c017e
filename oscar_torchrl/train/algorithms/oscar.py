"""oscar: OSCARLoss on D and D_ood (Algorithm 1; Eq. 3, 8, 9), the trainer's default."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from omegaconf import II, OmegaConf

from oscar_torchrl.data.buffers import OOD_PAIRINGS
from oscar_torchrl.manifold import default_latent_dim
from oscar_torchrl.objectives import OSCARLoss
from oscar_torchrl.train.algorithms.conservative import (
    ConservativeLossNode,
    ConservativeSAC,
    ConservativeTrainNode,
)
from oscar_torchrl.train.config import AlgoConfig, ConfigError, RunConfig, check_rates, finite_positive

__all__ = ["APPENDIX_B", "OSCAR", "OSCARLossNode", "OSCARRunConfig", "OODConfig", "VAEConfig", "appendix_b"]

#: Appendix B's presets, (ood.alpha, loss.beta) per dataset type: alpha 0.005 and beta 5 for
#: medium-expert and expert, alpha 0.01 and beta 0.5 for every other dataset (None)
APPENDIX_B = {"medium-expert": (0.005, 5.0), "expert": (0.005, 5.0), None: (0.01, 0.5)}


def appendix_b(key: str, dataset: str) -> float:
    """Appendix B's ``alpha`` or ``beta`` for ``dataset``: the defaults of ood.alpha and loss.beta."""
    alpha, beta = APPENDIX_B.get(dataset, APPENDIX_B[None])
    return {"alpha": alpha, "beta": beta}[key]


if not OmegaConf.has_resolver("oscar_appendix_b"):
    OmegaConf.register_new_resolver("oscar_appendix_b", appendix_b)


@dataclass
class VAEConfig:
    steps: int = 10_000  # Table A1's 10,000 "epochs", read as gradient steps
    batch_size: int = 128
    lr: float = 1e-3
    latent_dim: Optional[int] = None  # None: the paper's, manifold.default_latent_dim(state_dim)
    hidden: List[int] = field(default_factory=lambda: [128, 128])


@dataclass
class OODConfig:
    alpha: float = II("oscar_appendix_b:alpha,${dataset.name}")  # the dataset's APPENDIX_B preset
    # independent: each step's OOD states are drawn apart from its transitions (Algorithm 1);
    # paired: each transition's OOD state is its own state's perturbation (data.buffers.JointBatchSource)
    pairing: str = "independent"
    chunk_size: int = 4096


@dataclass
class OSCARLossNode(ConservativeLossNode):
    beta: float = II("oscar_appendix_b:beta,${dataset.name}")  # the dataset's APPENDIX_B preset


@dataclass
class OSCARRunConfig(RunConfig):
    algo: AlgoConfig = field(default_factory=lambda: AlgoConfig(name="oscar"))
    loss: OSCARLossNode = field(default_factory=OSCARLossNode)
    vae: VAEConfig = field(default_factory=VAEConfig)
    ood: OODConfig = field(default_factory=OODConfig)
    train: ConservativeTrainNode = field(default_factory=ConservativeTrainNode)


class OSCAR(ConservativeSAC):
    """OSCARLoss, with the VAE and D_ood it is conservative at (Algorithm 1)."""

    name = "oscar"
    run_config = OSCARRunConfig
    loss_class = OSCARLoss
    uses_ood_states = True

    def check(self) -> None:
        cfg = self.cfg
        checks = (
            (finite_positive(cfg.ood.alpha), f"ood.alpha must be finite and > 0, got {cfg.ood.alpha}"),
            (
                cfg.ood.pairing in OOD_PAIRINGS,
                f"ood.pairing must be one of {', '.join(OOD_PAIRINGS)}, got {cfg.ood.pairing!r}",
            ),
            (
                cfg.vae.latent_dim is None or cfg.vae.latent_dim >= 1,
                f"vae.latent_dim must be >= 1, got {cfg.vae.latent_dim}",
            ),
            (cfg.vae.steps >= 0, f"vae.steps must be >= 0, got {cfg.vae.steps}"),
            (cfg.vae.batch_size >= 1, f"vae.batch_size must be >= 1, got {cfg.vae.batch_size}"),
        )
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        check_rates(cfg.vae, "vae", "lr")
        super().check()

    def check_against_data(self, state_dim: int, num_transitions: int) -> None:
        """The latent size and the VAE's batch, then the shared checks."""
        vae = self.cfg.vae
        latent = vae.latent_dim if vae.latent_dim is not None else default_latent_dim(state_dim)
        if not 1 <= latent < state_dim:
            raise ConfigError(
                f"vae.latent_dim must be between 1 and the state dim - 1 ({state_dim - 1}), got {latent}"
            )
        super().check_against_data(state_dim, num_transitions)
        if vae.batch_size > num_transitions:
            raise ConfigError(
                f"vae.batch_size={vae.batch_size} is larger than the dataset ({num_transitions} transitions)"
            )

    def summary_fields(self) -> dict:
        return {
            **super().summary_fields(),
            "ood_alpha": self.cfg.ood.alpha,
            "ood_pairing": self.cfg.ood.pairing,
        }
