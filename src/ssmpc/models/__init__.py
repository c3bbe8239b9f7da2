"""Surrogate models of the manipulator: SSM (the paper's), linear Koopman and constant curvature."""

from ssmpc.models.base import NotFittedError, SurrogateModel
from ssmpc.models.discretization import DiscreteModel, discretize
from ssmpc.models.io import MODEL_KINDS, ModelFormatError, load_model, model_class, save_model
from ssmpc.models.prediction import nmte_percent, prediction_errors

__all__ = [
    "MODEL_KINDS",
    "DiscreteModel",
    "ModelFormatError",
    "NotFittedError",
    "SurrogateModel",
    "discretize",
    "load_model",
    "model_class",
    "nmte_percent",
    "prediction_errors",
    "save_model",
]
