"""Fitting texture maps and vertex colours (`fitting._maps`, `fitting._mapfit`): free names,
recovery of a map from a few views, undetermined texels, the files a fit writes."""

from __future__ import annotations

import json
import os
import sys

import equinox as eqx
import jax
import numpy as np
import pytest

import fitting
import jaxphong as jp
from fitting._params import ParameterError, resolve

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import texture_fit  # noqa: E402  (the benchmark's problem: spot, views around it)

MAP = "materials.spot.diffuse_map"


@pytest.fixture(scope="module")
def spot():
    return jp.load_scene(jp.example_path("spot-textured.json"))


def test_names(spot):
    assert [p.name for p in resolve("kd_map,ks,shininess", spot)] == [MAP, "materials.spot.specular",
                                                                      "materials.spot.shininess"]
    assert [p.name for p in resolve(MAP, spot)] == [MAP]
    with pytest.raises(ParameterError, match="no vertex colours"):
        resolve("vertex_colors", spot)
    with pytest.raises(ParameterError, match="no back materials"):
        resolve("materials.spot.back.diffuse_map", spot)
    with pytest.raises(ParameterError, match="given twice"):
        resolve(f"kd_map,{MAP}", spot)


@pytest.fixture(scope="module")
def recovered():
    # Small: two 64x64 views, a 16x16 map (the benchmark's figures are 160x160 and 64x64).
    _, targets, starts, truth = texture_fit.problem(64, 16, n_views=2)
    return fitting.fit(starts, targets, MAP), truth, starts


def test_recovers_the_map(recovered):
    result, truth, starts = recovered
    assert result.converged, result.message
    m = result.maps[MAP]
    median, p95, undetermined, seen = texture_fit.errors(result, truth)
    assert seen > 100
    assert median <= 2e-3 and p95 <= 2e-2, (median, p95)
    # Texels no pixel samples are reported and keep their start: never invented.
    unseen = np.asarray(m["coverage"]) == 0
    assert undetermined == int(unseen.sum()) > 0
    assert any(MAP in u and "no pixel samples" for u in result.unidentified)
    start = np.asarray(starts[0].material.diffuse_map[0].texels)
    assert np.array_equal(np.asarray(m["values"])[unseen], start[unseen])
    assert np.array_equal(np.asarray(result.scenes[0].material.diffuse_map[0].texels), np.asarray(m["values"]))
    # Standard errors: finite where seen, inf where not, falling with coverage.
    se = np.asarray(m["stderr"])
    assert np.all(np.isfinite(se[~unseen])) and np.all(np.isinf(se[unseen]))
    assert 0 < m["stderr_median"] <= m["stderr_p95"]
    assert result.maps[MAP]["size"] == [16, 16]


def test_writes_the_map(recovered, tmp_path):
    from fitting._io import write_mtl, write_result

    result, _, _ = recovered
    write_result(str(tmp_path / "RESULT.json"), result)
    record = json.loads((tmp_path / "RESULT.json").read_text())
    entry = record["maps"][MAP]
    assert entry["undetermined"] == result.maps[MAP]["undetermined"]
    back = jp.read_texels(str(tmp_path / entry["file"]))
    assert np.max(np.abs(back - np.asarray(result.maps[MAP]["values"]))) < 1e-4  # 16-bit
    write_mtl(str(tmp_path / "fitted.mtl"), result.scenes[0])
    text = (tmp_path / "fitted.mtl").read_text()
    assert "map_Kd fitted-spot-diffuse-map.png" in text
    assert (tmp_path / "fitted-spot-diffuse-map.png").exists()
    with pytest.raises(fitting.FitError, match="overwrite an input"):
        write_mtl(str(tmp_path / "fitted.mtl"), result.scenes[0], inputs=[str(tmp_path / "fitted-spot-diffuse-map.png")])


def test_recovers_vertex_colours():
    """Vertex colours (glColorMaterial: they replace ambient and diffuse) of spot, from two
    phong views, fitted from grey; a vertex colour affects the pixels of its triangles."""
    scenes = texture_fit.views(48, 2, "spot.json")
    vertices = np.asarray(scenes[0].mesh.vertices, np.float64)
    lo, hi = vertices.min(0), vertices.max(0)
    truth = np.ones((vertices.shape[0], 4), np.float32)
    truth[:, :3] = 0.2 + 0.7 * (vertices - lo) / (hi - lo)
    with_colours = lambda s, c: eqx.tree_at(lambda x: x.mesh.vertex_colors, s, jax.device_put(c),
                                            is_leaf=lambda x: x is None)
    targets = [np.asarray(jp.render(with_colours(s, truth)), np.float64) for s in scenes]
    grey = np.full_like(truth, 0.5)
    grey[:, 3] = 1.0
    result = fitting.fit([with_colours(s, grey) for s in scenes], targets, "vertex_colors")
    assert result.converged, result.message
    m = result.maps["vertex_colors"]
    count = np.asarray(m["coverage"])
    err = np.abs(np.asarray(m["values"])[:, :3] - truth[:, :3])
    assert np.median(err[count >= 3]) <= 2e-3, np.median(err[count >= 3])
    assert m["undetermined"] == int(np.sum(count == 0)) > 0
    assert np.array_equal(np.asarray(m["values"])[count == 0], grey[count == 0])
    assert np.array_equal(np.asarray(result.scenes[0].mesh.vertex_colors), np.asarray(m["values"]))


def test_coarse_to_fine_from_a_material_without_a_map():
    """A material without a map starts from 1x1 (its diffuse colour) and doubles while the
    images support it, up to map_size."""
    true_scenes, targets, starts, truth = texture_fit.problem(48, 8, n_views=2)
    plain = []
    for s in starts:
        s = eqx.tree_at(lambda x: x.material.diffuse_map, s, (None,), is_leaf=lambda x: x is None)
        diffuse = np.array(s.material.diffuse)
        diffuse[0, :3] = 0.5
        plain.append(eqx.tree_at(lambda x: x.material.diffuse, s, jax.device_put(diffuse)))
    result = fitting.fit(plain, targets, "kd_map", map_size=4)
    m = result.maps[MAP]
    sizes = [level["size"] for level in m["levels"]]
    assert sizes[0] == [1, 1] and all(b[0] == 2 * a[0] for a, b in zip(sizes, sizes[1:]))
    assert m["size"] == [4, 4], m["levels"]
    rmses = [level["rmse"] for level in m["levels"]]
    assert all(b < a for a, b in zip(rmses, rmses[1:])) and result.rmse < 0.6 * result.initial_rmse, rmses
    assert "coarse to fine" in result.message
    assert np.asarray(result.scenes[0].material.diffuse)[0, :3].tolist() == [1.0, 1.0, 1.0]


def test_map_with_scalar_parameters():
    """kd_map with ks: both fitted in one solve, the scalar reported as today's are."""
    true_scenes, targets, starts, truth = texture_fit.problem(48, 8, n_views=2)
    ks = float(np.asarray(true_scenes[0].material.specular)[0, 0])
    low = []
    for s in starts:
        specular = np.array(s.material.specular)
        specular[0, :3] = 0.5 * ks
        low.append(eqx.tree_at(lambda x: x.material.specular, s, jax.device_put(specular)))
    result = fitting.fit(low, targets, "kd_map,ks")
    assert result.converged, result.message
    assert np.allclose(result.params["materials.spot.specular"], ks, atol=1e-3), result.params
    assert all(np.isfinite(result.stderr["materials.spot.specular"]))
    median, p95, _, _ = texture_fit.errors(result, truth)
    assert median <= 2e-3 and p95 <= 2e-2, (median, p95)


def test_smoothness_prior_is_off_by_default_and_reported_when_on(recovered):
    result, _, _ = recovered
    assert "smoothness" not in result.maps[MAP] and not any("smoothness" in w for w in result.warnings)
    _, targets, starts, truth = texture_fit.problem(48, 8, n_views=1)
    smooth = fitting.fit(starts, targets, MAP, map_smoothness=1e-4)
    assert smooth.maps[MAP]["smoothness"]["weight"] == 1e-4
    assert any("smoothness prior" in w for w in smooth.warnings)
    assert smooth.rmse < 0.1 * smooth.initial_rmse
    with pytest.raises(fitting.FitError, match="map_smoothness"):
        fitting.fit(starts, targets, MAP, map_smoothness=-1.0)


def test_peer_export_splits_the_mesh_at_seams(spot, tmp_path):
    """The texture problem as the Mitsuba peer reads it: one vertex per distinct (position,
    texture coordinate) corner, so that every face corner keeps its position, normal and
    (s, t) (no rendering, no peer needed)."""
    from benchmarks import peer_problems

    truth = np.full((8, 8, 4), 0.25, np.float32)
    seen = np.zeros((8, 8), bool)
    seen[2:5, 3] = True
    path = str(tmp_path / "problem.npz")
    peer_problems.export_texture(path, [spot, spot], truth, seen)
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    m = spot.mesh
    faces, ft = np.asarray(m.faces), np.asarray(m.face_texcoords)
    assert np.array_equal(d["positions"][d["faces"]], np.asarray(m.vertices, np.float64)[faces])
    assert np.array_equal(d["normals"][d["faces"]], np.asarray(m.normals, np.float64)[faces])
    assert np.array_equal(d["uvs"][d["faces"]], np.asarray(m.texcoords, np.float64)[ft])
    assert len(m.vertices) < len(d["positions"]) <= len(m.vertices) + len(m.texcoords)  # seams only
    assert d["eyes"].shape == (2, 3) and d["truth"].shape == (8, 8, 3) and np.array_equal(d["seen"], seen)
    assert float(d["threshold"]) == peer_problems.THRESHOLD
    assert not (tmp_path / "problem.npz.tmp.npz").exists()
