"""Self-collision score: an RBF-kernel SVM on normalised joint configurations (SDF-SC eq. 4-9).

S(q) = sum_i alpha_i y_i exp(-gamma ||x(q) - x_i||^2) + b, positive = free, with x(q) the configuration
normalised by the joint limits; a continuous joint enters as (cos q, sin q), so that S is periodic in it.
P(s) = -1 / (1 + exp(k s + b0)) maps the score into [-1, 0] so that it adds to the SDF: D = Gamma + P(S).
The data are labelled by the robot's exact check over the SRDF pairs.

Validation and test sets are plain uniform samples drawn from independent streams; only the training
set is enriched with pairs of nearby (free, colliding) configurations bisected towards the boundary.

By concern: ``settings`` (a run's settings, labels), ``features`` (the SVM's inputs), ``data`` (labelling,
caching, boundary pairs), ``model`` (the stored SVM: score, gradient, P(s), save, load), ``verdict`` (caught,
kept, thresholds, the histogram), ``train`` (search and fit). The names below are the package's surface.
"""

from .data import LABEL_CHUNK, boundary_pairs, label_configurations, make_dataset, uniform_split
from .features import input_columns, normalise
from .model import P_HIGH, P_LOW, PERIODIC_KEY, SC_ARRAYS, SC_META, SelfCollisionModel, penalty_coefficients
from .settings import COLLIDING, FREE, NORM_MODES, SelfCollisionSettings
from .train import search, train_selfcollision
from .verdict import evaluate, evaluate_selfcollision, plot_scores

__all__ = [
    "COLLIDING",
    "FREE",
    "LABEL_CHUNK",
    "NORM_MODES",
    "PERIODIC_KEY",
    "P_HIGH",
    "P_LOW",
    "SC_ARRAYS",
    "SC_META",
    "SelfCollisionModel",
    "SelfCollisionSettings",
    "boundary_pairs",
    "evaluate",
    "evaluate_selfcollision",
    "input_columns",
    "label_configurations",
    "make_dataset",
    "normalise",
    "penalty_coefficients",
    "plot_scores",
    "search",
    "train_selfcollision",
    "uniform_split",
]
