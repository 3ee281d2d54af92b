"""Which solver a fit runs: a description the host holds (`Solver`), built into the
optimistix solver only inside the traced programs that step it (`Solver.build`).

Why a description: the solver loop runs on the host, but everything it asks of the
solver (its initial state, a step, whether it has terminated) happens in compiled
programs, which a warm process loads from the cache without tracing them. A process that
only holds a `Solver` never imports optimistix or lineax (0.18 s of its start,
`benchmarks.process_floor`); a cold one imports them when it traces. A `Solver` has only
static fields, so it keys the kept programs by its values (`jaxphong.kept_call`).
"""

from __future__ import annotations

import equinox as eqx

from ._checks import FitError
from ._names import SOLVERS

class Solver(eqx.Module):
    """A fit's solver by name and tolerances (all static: no arrays).

    name: one of `SOLVERS`; "scaled-lm", Levenberg-Marquardt with Marquardt's scaling
        (`fitting._marquardt`), for free values of several materials; or
        "map-gauss-newton", Gauss-Newton with matrix-free conjugate-gradient steps
        (`fitting._normal_cg`), for texture maps and vertex colours.
    rtol, atol: optimistix's relative and absolute tolerances.
    learning_rate: Adam's (only "adam").
    """

    name: str = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    learning_rate: float = eqx.field(static=True, default=0.02)

    @property
    def least_squares(self) -> bool:
        """A least-squares solver (its steps model the residual; its state holds it)."""
        return self.name not in ("bfgs", "adam")

    def build(self):
        """The optimistix solver (imports optimistix and lineax, and optax for Adam)."""
        import optimistix as optx

        if self.name == "map-gauss-newton":
            from ._normal_cg import NormalCG

            return optx.GaussNewton(rtol=self.rtol, atol=self.atol, linear_solver=NormalCG())
        if self.name == "bfgs":
            return optx.BFGS(rtol=self.rtol, atol=self.atol)
        if self.name == "adam":
            import optax  # (here: the other solvers need none of its ~0.1 s of imports)

            return optx.OptaxMinimiser(optax.adam(self.learning_rate), rtol=self.rtol, atol=self.atol)
        from ._tall_qr import TallQR

        if self.name == "scaled-lm":
            from ._marquardt import ScaledLevenbergMarquardt

            return ScaledLevenbergMarquardt(self.rtol, self.atol, TallQR())
        kind = {"lm": optx.LevenbergMarquardt, "gauss-newton": optx.GaussNewton, "dogleg": optx.Dogleg}[self.name]
        return kind(rtol=self.rtol, atol=self.atol, linear_solver=TallQR())


def describe_solver(name: str, rtol: float = 1e-4, atol: float = 1e-6, learning_rate: float = 0.02,
           params=None) -> Solver:
    """The `Solver` for a name in `SOLVERS` (see `fitting.make_solver`): "lm" for free
    `params` that hold values of several materials is "scaled-lm"."""
    if name not in SOLVERS:
        raise FitError(f"solver: expected one of {list(SOLVERS)}, got {name!r}")
    if name == "lm" and several_materials(params or ()):
        name = "scaled-lm"
    return Solver(name, float(rtol), float(atol), float(learning_rate))


def map_solver(rtol: float, atol: float) -> Solver:
    """Gauss-Newton with each step's least-squares problem solved by conjugate gradients
    on its normal equations, matrix-free (`NormalCG` on the residual's linearisation).
    Not Levenberg-Marquardt: its damped operator needs the same number of
    conjugate-gradient iterations per step and its trust region took 21 steps where
    Gauss-Newton took 14 (and ended in a failed linear solve); with the image linear in
    the texels, Gauss-Newton's full step is what the problem needs, truncated CG keeps it
    short along the directions the images barely see, and the loop keeps the best point
    seen."""
    return Solver("map-gauss-newton", float(rtol), float(atol))


def several_materials(params) -> bool:
    """Whether free `params` (`fitting.Param`s) hold values of more than one material of
    a scene of several (`Scene.material_names`)."""
    return len({p.row for p in params if p.owner in ("material", "back_material") and p.row is not None}) > 1
