"""Where solvers fail, failures are reported: no fit claims success (`FitResult.ok`) with
parameters off by more than `suite.ACCURATE`; and the default solver succeeds across the
envelope the README documents. The cases are `benchmarks.suite.STRESS` (see
`python -m benchmarks.stability` for the whole matrix and its chart)."""

import pytest

from benchmarks import suite

SIZE = 96

# The README's envelope for the default solver (Levenberg-Marquardt): it must return
# ok and accurate on each of these.
ENVELOPE = ["baseline", "guess-x10", "guess-x0.1", "guess-zero-specular", "grazing", "noise-0.01",
            "noise-0.05", "8bit", "blinn-target-phong-model"]
# Outside it: the fit must say so (not ok), whatever the values.
REPORTED = ["shininess-200", "no-highlight", "phong-target-gouraud-model", "smoothed-mesh",
            "attenuation-one-image"]


@pytest.fixture(scope="module")
def problems():
    cache = {}

    def get(case):
        if case not in cache:
            cache[case] = suite.stress(case, SIZE)
        return cache[case]
    return get


@pytest.mark.parametrize("case", ENVELOPE)
def test_default_solver_succeeds_inside_the_envelope(problems, case):
    problem, kw = problems(case)
    rec = suite.run(problem, "lm", **kw)
    assert suite.outcome(rec) == "ok", rec


@pytest.mark.parametrize("case", REPORTED)
def test_failures_outside_the_envelope_are_reported(problems, case):
    problem, kw = problems(case)
    rec = suite.run(problem, "lm", **kw)
    assert not rec["ok"], rec
    assert rec["status"] != "converged" or rec["unidentified"] or rec["warnings"]


@pytest.mark.parametrize("solver", ["gauss-newton", "dogleg", "bfgs", "adam"])
@pytest.mark.parametrize("case", ["guess-x10", "saturated"])
def test_no_solver_fails_silently(problems, case, solver):
    problem, kw = problems(case)
    rec = suite.run(problem, solver, max_steps=200, **kw)
    assert suite.outcome(rec) != "silent failure", rec


def test_outcome_classification():
    base = {"param_error": 0.5, "ok": True}
    assert suite.outcome(base) == "silent failure"
    assert suite.outcome({**base, "ok": False}) == "flagged"
    assert suite.outcome({"param_error": 1e-4, "ok": False}) == "flagged, accurate"
    assert suite.outcome({"param_error": 1e-4, "ok": True}) == "ok"
