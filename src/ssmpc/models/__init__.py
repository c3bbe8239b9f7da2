"""Surrogate models of the manipulator: SSM (the paper's), linear Koopman and constant curvature,
and the shared input path in front of any of them (``input_path``: dead time, actuator lag, |u|
features, creep filters; :mod:`ssmpc.models.input_path`). :func:`ssmpc.models.delay.fit_model`
fits every kind the same way; by default the SSM behind the full shared path, Koopman and CC on
their own (:mod:`ssmpc.models.defaults`)."""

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
