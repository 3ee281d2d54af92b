"""Fitting materials and lights to images with optimistix (builds on jaxphong).

    result = fitting.fit(scene, target_image, "kd,ks,shininess")
"""

from ._fit import FitError as FitError, FitResult as FitResult, SOLVERS as SOLVERS
from ._fit import fit as fit, identifiability as identifiability, make_solver as make_solver
from ._fit import make_target as make_target
from ._params import Param as Param, ParameterError as ParameterError, resolve as resolve
from ._select import select_model as select_model
from ._many import fit_many as fit_many
from ._many import fit_multistart as fit_multistart
from ._photo import Encoding as Encoding, TargetImage as TargetImage, read_target as read_target
from ._plot import plot_fit as plot_fit
