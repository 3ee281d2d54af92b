"""Fitting materials and lights to images with optimistix (builds on jaxphong).

    result = fitting.fit(scene, target_image, "kd,ks,shininess")

The names below are imported when first used, so that `import fitting` (and the
`jaxphong` command's start-up, its --help, and its handling of Ctrl-C) does not wait for
JAX to load.
"""

from __future__ import annotations

import importlib

TYPE_CHECKING = False  # (typing's, without importing typing: start-up is what this is for)
if TYPE_CHECKING:  # what the names are, for type checkers and the API reference
    from ._checks import FitError as FitError
    from ._fit import SOLVERS as SOLVERS
    from ._fit import fit as fit
    from ._fit import make_solver as make_solver
    from ._many import fit_many as fit_many
    from ._multistart import fit_multistart as fit_multistart
    from ._params import Param as Param
    from ._params import ParameterError as ParameterError
    from ._params import resolve as resolve
    from ._photo import Encoding as Encoding
    from ._photo import TargetImage as TargetImage
    from ._photo import read_target as read_target
    from ._plot import plot_fit as plot_fit
    from ._report import FitResult as FitResult
    from ._report import identifiability as identifiability
    from ._select import select_model as select_model
    from ._target import make_target as make_target

# public name -> the module that defines it
_WHERE = {
    "FitError": "._checks", "FitResult": "._report", "SOLVERS": "._fit", "fit": "._fit",
    "identifiability": "._report", "make_solver": "._fit", "make_target": "._target",
    "Param": "._params", "ParameterError": "._params", "resolve": "._params",
    "select_model": "._select",
    "fit_many": "._many", "fit_multistart": "._multistart",
    "Encoding": "._photo", "TargetImage": "._photo", "read_target": "._photo",
    "plot_fit": "._plot",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'fitting' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name], __name__), name)
    globals()[name] = value  # once: later look-ups are plain attribute reads
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
