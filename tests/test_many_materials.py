"""A fit of every material of a scene at once: it converges on what the images determine
and names the rest once, grouped by material."""

import re

import numpy as np
import pytest

import fitting
import jaxphong as jp
from fitting._unidentified import by_material

SIZE = 48
NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox", "light")


def test_the_cornell_box_with_every_material_free_converges_and_names_each_undetermined_value_once():
    truth = jp.load_scene(jp.example_path("cornell-box.json")).replace(width=SIZE, height=SIZE)
    assert truth.material_names == NAMES
    # As a PNG target holds it: 8-bit steps, the noise floor the report assumes.
    target = np.round(np.asarray(jp.render(truth), np.float64) * 255) / 255
    # From the shipped values, as `jaxphong fit --scene cornell-box.json` starts: every
    # specular colour 0 starts at 0.02 (as any guess at that bound does) and has a
    # highlight to lose, the shortBox's 0.4 is right. Optimistix's Levenberg-Marquardt
    # stopped here at 100 steps, the walls' specular colours still at 0.018.
    r = fitting.fit(truth, target, "kd,ks,shininess")
    assert r.status == "converged" and r.steps < r.max_steps, (r.status, r.message, r.steps)

    # One entry per material, each value once: no material and no field named twice.
    entries = [u for u in r.unidentified if " ~ " not in u]
    named = {}
    for u in entries:
        m = re.fullmatch(r"materials\.(\w+): ([\w\[\],]+(?:, [\w\[\],]+)*)(?: \((.+)\))?", u)
        assert m, u
        fields = [f.split("[")[0] for f in m.group(2).split(", ")]
        assert m.group(1) not in named and len(set(fields)) == len(fields), r.unidentified
        named[m.group(1)] = (fields, m.group(3))
    assert len(r.unidentified) <= len(NAMES), r.unidentified
    # The light saturates every pixel it covers (emission 17): nothing of it is seen.
    assert named["light"] == (["diffuse", "specular", "shininess"], "no fitted pixel depends on them")
    # Only the short box has a highlight (specular 0.4, shininess 20); the walls' and
    # the tall box's specular colour is 0, so their shininess cannot be seen.
    assert "shortBox" not in named
    for name in ("floor", "ceiling", "backWall", "rightWall", "leftWall", "tallBox"):
        assert "diffuse" not in named.get(name, ([], ""))[0] and "shininess" in named[name][0], r.unidentified

    # What is determined is near the truth.
    for p in fitting.resolve("kd,ks,shininess", truth):
        material, field = p.name.split(".")[1:]
        if material in named and field in named[material][0]:
            continue
        true = np.asarray(p.get(truth), np.float64)
        fitted = np.asarray(r.params[p.name])
        if field == "specular":  # 0 at the truth
            np.testing.assert_allclose(fitted, true, atol=0.01, err_msg=p.name)
        else:
            np.testing.assert_allclose(fitted, true, rtol=0.02, err_msg=p.name)
    np.testing.assert_allclose(r.params["materials.shortBox.specular"], 0.4, rtol=0.01)
    assert r.params["materials.shortBox.shininess"][0] == pytest.approx(20, rel=0.01)



def names(*materials):
    return ([f"materials.{m}.{f}[{c}]" for f in ("diffuse", "specular") for m in materials for c in "rgb"]
            + [f"materials.{m}.shininess" for m in materials])


def test_grouping_folds_components_and_drops_combinations_already_named():
    n = names("a", "b.001")
    seen = [not x.startswith("materials.b.001.diffuse") for x in n]
    found = (["materials.a.specular[r]", "materials.a.specular[g]", "materials.a.specular[b]", "materials.a.shininess",
              "materials.b.001.diffuse[r]", "materials.b.001.diffuse[g]", "materials.b.001.diffuse[b]",
              "materials.b.001.specular[g]"]
             + ["materials.a.specular[g] ~ materials.a.specular[r]",  # both named above: dropped
                "materials.a.diffuse[r] ~ materials.a.specular[r]",  # a diffuse channel: kept
                "materials.a.specular[r] ~ materials.a.diffuse[r]",  # the same set again: dropped
                "materials.a.diffuse[r] ~ materials.b.001.diffuse[g]"])  # two materials: as it is
    assert by_material(found, n, seen) == [
        "materials.a: specular, shininess (its highlight is not seen)",
        "materials.b.001: diffuse, specular[g]",
        "materials.a: diffuse[r] ~ specular[r]",
        "materials.a.diffuse[r] ~ materials.b.001.diffuse[g]"]
    only_unseen = ["materials.b.001.diffuse[r]", "materials.b.001.diffuse[g]", "materials.b.001.diffuse[b]"]
    assert by_material(only_unseen, n, seen) == ["materials.b.001: diffuse (no fitted pixel depends on them)"]


def test_one_material_scenes_keep_their_names():
    n = ["material.diffuse[r]", "material.diffuse[g]", "material.diffuse[b]", "material.shininess",
         "lights[0].linear_attenuation"]
    found = ["material.shininess", "lights[0].linear_attenuation ~ material.diffuse[r]"]
    assert by_material(found, n, [True] * 5) == found


def test_stall_rule():
    from fitting._loop import STALL_STEPS, stalled
    noise = 0.01
    flat = [1.0] + [0.5] * (STALL_STEPS + 1)
    assert not stalled(flat[:-1], noise)  # the window reaches back to the fall from 1.0
    assert not stalled([0.5] * STALL_STEPS, noise)  # not before STALL_STEPS steps
    assert stalled(flat, noise)
    # Falling by more than the noise variance and 0.1% of itself: still moving.
    falling = [1.0 - 0.002 * k for k in range(STALL_STEPS + 1)]
    assert not stalled(falling, noise)
    # Within the noise variance (1e-4) over the window, at a misfit far below 1e-4 / 1e-3.
    assert stalled([1e-6 * 0.5 ** k for k in range(STALL_STEPS + 1)], noise)
    # A noise-free fit falling by orders of magnitude is left to the solver's tolerances.
    assert not stalled([1e-2 * 1e-3 ** k for k in range(STALL_STEPS + 1)], noise)
