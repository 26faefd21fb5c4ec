"""Calibration of the Tis Isat coefficients (avis, bvis, h/d) against measured depths.

The exact derivative of an SPH rollout is useful only inside its predictability
horizon (particle-scale chaos); over a whole event calibration targets the
gradient of the *expected* loss of time-filtered observables, estimated by the
objects in :mod:`calibration.estimators`, weighted by the measured realisation
spread (:class:`EnsembleNoise`) and fitted by the optimisers of :mod:`calibration.fit`,
with the runs of each iteration on the executors of :mod:`calibration.parallel`.
"""
from .estimators import EnsembleDifference, Estimate, ForwardMode, RestartedTangents
from .fit import EnsembleNoise, FitResult, FixedNoise, adam, assess, lbfgs, levenberg_marquardt, nelder_mead
from .observations import ObservationError, Observations, load_csv
from .parallel import Dask, InProcess, LocalProcesses, Run, Runner
from .parameters import Parameter, ParameterError, ParameterSpace, space_from_dict
from .rollout import FaultError, Problem

__all__ = ["EnsembleDifference", "Estimate", "ForwardMode", "RestartedTangents", "EnsembleNoise", "FitResult", "FixedNoise", "adam",
           "assess", "lbfgs", "levenberg_marquardt", "nelder_mead", "ObservationError", "Observations", "load_csv", "Dask",
           "InProcess", "LocalProcesses", "Run", "Runner", "Parameter", "ParameterError", "ParameterSpace",
           "space_from_dict", "FaultError", "Problem"]
