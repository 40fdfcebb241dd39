"""Encoder and world-model losses, one TorchRL ``LossModule`` per file."""

from torchrl_jepa.objectives.common import WindowLoss
from torchrl_jepa.objectives.contrastive import ContrastiveLoss
from torchrl_jepa.objectives.inverse_dynamics import InverseDynamicsLoss
from torchrl_jepa.objectives.latent_map import LatentMapLoss
from torchrl_jepa.objectives.prediction import JEPAPredictionLoss
from torchrl_jepa.objectives.regressive import RegressiveLoss
from torchrl_jepa.objectives.value_distance import ValueDistanceLoss
from torchrl_jepa.objectives.vcreg import VCRegLoss

__all__ = [
    "ContrastiveLoss",
    "InverseDynamicsLoss",
    "JEPAPredictionLoss",
    "LatentMapLoss",
    "RegressiveLoss",
    "VCRegLoss",
    "ValueDistanceLoss",
    "WindowLoss",
]
