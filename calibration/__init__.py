"""Calibration of the Tis Isat coefficients (avis, bvis, h/d) against measured depths.

The exact derivative of an SPH rollout is useful only inside its predictability
horizon (particle-scale chaos); over a whole event calibration targets the
gradient of the *expected* loss of time-filtered observables, estimated by the
objects in :mod:`calibration.estimators`.
"""
from .observations import ObservationError, Observations, load_csv
from .parameters import Parameter, ParameterError, ParameterSpace, space_from_dict
from .rollout import FaultError, Problem

__all__ = ["ObservationError", "Observations", "load_csv", "Parameter", "ParameterError",
           "ParameterSpace", "space_from_dict", "FaultError", "Problem"]
