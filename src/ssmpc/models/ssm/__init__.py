"""The SSM surrogate model: causal delay embedding, SVD chart, polynomial reduced dynamics; its
state is the chart, its inputs act directly (lag, |u| features and creep are the shared input
path's, :mod:`ssmpc.models.input_path`)."""

from ssmpc.models.ssm.chart import SVDChart, n_from_singular_values
from ssmpc.models.ssm.embedding import delay_embed, time_derivative
from ssmpc.models.ssm.features import PolynomialFeatures, exponent_table
from ssmpc.models.ssm.model import SSMModel
from ssmpc.models.ssm.regression import stabilize_linear_part

__all__ = [
    "PolynomialFeatures",
    "SSMModel",
    "SVDChart",
    "delay_embed",
    "exponent_table",
    "n_from_singular_values",
    "stabilize_linear_part",
    "time_derivative",
]
