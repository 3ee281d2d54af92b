"""The renderer compiles only the lighting terms a scene uses (`jp.Terms`, `jp.simplify`)."""

import jax
import numpy as np
import pytest

import fitting
import jaxphong as jp
import scenes

MATTE = {"ambient": [0.2, 0.2, 0.2, 1], "diffuse": [0.7, 0.4, 0.3, 1], "specular": [0, 0, 0, 1]}


def _equations(jaxpr) -> int:
    """Equations in a jaxpr, those of the jaxprs inside it (switch branches, loops) too."""
    total = 0
    for eqn in jaxpr.eqns:
        total += 1
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    total += _equations(inner)
    return total


@pytest.mark.parametrize("lights,material,expected", [
    ("directional", None, jp.Terms(positional=False, attenuation=False, spot=False, specular=True)),
    ("point", None, jp.Terms(positional=True, attenuation=True, spot=False, specular=True)),
    ("spot", None, jp.Terms(positional=True, attenuation=False, spot=True, specular=True)),
    ("several", None, jp.Terms(True, True, True, True)),
    ("directional", MATTE, jp.Terms.none()),
])
def test_simplify_reads_the_terms_off_the_values_and_renders_the_same(lights, material, expected):
    scene = scenes.make("spot", lights, "phong", size=(48, 40), material=material)
    simple = jp.simplify(scene)
    assert simple.terms == expected
    full, cut = np.asarray(jp.render(scene)), np.asarray(jp.render(simple))
    np.testing.assert_allclose(cut, full, atol=2e-6)
    if expected != jp.Terms():  # less work: fewer operations in the compiled graph
        size = lambda s: _equations(jax.make_jaxpr(jp.render)(s).jaxpr)
        assert size(simple) < size(scene)


def test_dropping_a_term_the_values_use_changes_the_image():
    """The flags are real: a promise the values break shows (this is why fits keep the
    terms their free parameters can reach)."""
    scene = scenes.make("spot", "point", "phong", size=(48, 40))
    no_spec = scene.replace(terms=jp.Terms(specular=False))
    no_att = scene.replace(terms=jp.Terms(attenuation=False))
    full = np.asarray(jp.render(scene))
    assert np.abs(np.asarray(jp.render(no_spec)) - full).max() > 0.05
    assert np.abs(np.asarray(jp.render(no_att)) - full).max() > 0.05


def test_a_fit_keeps_the_terms_its_free_parameters_need():
    """Specular starting at zero with ks free: simplify alone would drop the specular term
    (and its gradient); the fit keeps it and recovers ks."""
    truth = scenes.make("spot", "directional", "phong", size=(64, 48))
    target = np.asarray(jp.render(truth))
    guess = truth.replace(material=truth.material.__class__(
        ambient=truth.material.ambient, diffuse=truth.material.diffuse,
        specular=(0.0, 0.0, 0.0, 1.0), emission=truth.material.emission,
        shininess=truth.material.shininess))
    assert not jp.simplify(guess).terms.specular
    result = fitting.fit(guess, target, "ks")
    assert result.converged, result.message
    np.testing.assert_allclose(result.params["material.specular"], np.asarray(truth.material.specular[:3]),
                               rtol=1e-3)
    assert result.scenes[0].terms.specular
