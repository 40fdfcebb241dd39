"""Networks of the JEPA world model and the (quasi-)distances of its representation space."""

from torchrl_jepa.models.distances import (
    IQE,
    EuclideanDistance,
    MappedDistance,
    SquaredDistance,
    make_distance,
)
from torchrl_jepa.models.encoders import (
    StateEncoder,
    count_parameters,
    encoder_module,
    make_encoder,
)
from torchrl_jepa.models.predictor import Predictor, predictor_module

__all__ = [
    "IQE",
    "EuclideanDistance",
    "MappedDistance",
    "Predictor",
    "SquaredDistance",
    "StateEncoder",
    "count_parameters",
    "encoder_module",
    "make_distance",
    "make_encoder",
    "predictor_module",
]
