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
def views64():
    """Two 64x64 views, a 16x16 map (the benchmark's figures are 160x160 and 64x64)."""
    return texture_fit.problem(64, 16, n_views=2)


@pytest.fixture(scope="module")
def views48():
    """Two 48x48 views and an 8x8 map: the problem of the fits with a prior or no map at
    the start (one problem, rendered once)."""
    return texture_fit.problem(48, 8, n_views=2)


@pytest.fixture(scope="module")
def recovered(views64):
    """(the fit, the true map, its starts, the true ks): kd_map and ks in one solve, the map
    from flat grey and ks from half its value. One fit for the map's tests and the
    scalar's (a fit's compiling is most of its time); a map alone is held to the same
    figures by notebooks/04_recover_texture.ipynb, which the suite runs."""
    true_scenes, targets, starts, truth = views64
    ks = float(np.asarray(true_scenes[0].material.specular)[0, 0])
    low = []
    for s in starts:
        specular = np.array(s.material.specular)
        specular[0, :3] = 0.5 * ks
        low.append(eqx.tree_at(lambda x: x.material.specular, s, jax.device_put(specular)))
    return fitting.fit(low, targets, "kd_map,ks"), truth, low, ks


def test_recovers_the_map(recovered):
    result, truth, starts, _ = recovered
    assert result.converged, result.message
    m = result.maps[MAP]
    median, p95, undetermined, seen = texture_fit.errors(result, truth)
    assert seen > 100
    assert median <= 2e-3 and p95 <= 2e-2, (median, p95)
    # Texels no pixel samples are reported and keep their start: never invented.
    unseen = np.asarray(m["coverage"]) == 0
    assert undetermined == int(unseen.sum()) > 0
    assert any(MAP in u and "no pixel samples" in u for u in result.unidentified), result.unidentified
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

    result, _, _, _ = recovered
    write_result(str(tmp_path / "RESULT.json"), result, mesh_dirs=[jp.example_path(".")] * len(result.scenes))
    record = json.loads((tmp_path / "RESULT.json").read_text())
    entry = record["maps"][MAP]
    assert entry["undetermined"] == result.maps[MAP]["undetermined"]
    back = jp.read_texels(str(tmp_path / entry["file"]))
    assert np.max(np.abs(back - np.asarray(result.maps[MAP]["values"]))) < 1e-4  # 16-bit
    # The recorded scene names that file, beside RESULT.json, and reads it back.
    from fitting._result_scene import load_scene_or_result
    assert record["scenes"][0]["materials"]["spot"]["diffuse_map"]["path"] == entry["file"]
    scene = load_scene_or_result(str(tmp_path / "RESULT.json"))
    assert np.array_equal(np.asarray(scene.material.diffuse_map[0].texels), back.astype(np.float32))
    assert "vertex_colors" not in record["maps"] and not list(tmp_path.glob("*.obj"))
    write_mtl(str(tmp_path / "fitted.mtl"), result.scenes[0])
    text = (tmp_path / "fitted.mtl").read_text()
    assert "map_Kd fitted-spot-diffuse-map.png" in text
    assert (tmp_path / "fitted-spot-diffuse-map.png").exists()
    with pytest.raises(fitting.FitError, match="overwrite an input"):
        write_mtl(str(tmp_path / "fitted.mtl"), result.scenes[0], inputs=[str(tmp_path / "fitted-spot-diffuse-map.png")])


@pytest.fixture(scope="module")
def spot_colours():
    """(grey starts, targets, truth (V, 4)) of spot's vertex colours seen in two phong views."""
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
    return [with_colours(s, grey) for s in scenes], targets, truth


def test_recovers_vertex_colours(spot_colours):
    """Vertex colours (glColorMaterial: they replace ambient and diffuse) of spot, from two
    phong views, fitted from grey; a vertex colour affects the pixels of its triangles.
    The callback sees every step: its loss and the colours as an array."""
    starts, targets, truth = spot_colours
    grey = np.asarray(starts[0].mesh.vertex_colors)
    seen = []
    result = fitting.fit(starts, targets, "vertex_colors",
                         callback=lambda step, loss, size, values: seen.append((step, loss, size, values)))
    assert result.converged, result.message
    m = result.maps["vertex_colors"]
    count = np.asarray(m["coverage"])
    err = np.abs(np.asarray(m["values"])[:, :3] - truth[:, :3])
    assert np.median(err[count >= 3]) <= 2e-3, np.median(err[count >= 3])
    assert m["undetermined"] == int(np.sum(count == 0)) > 0
    assert np.array_equal(np.asarray(m["values"])[count == 0], grey[count == 0])
    assert np.array_equal(np.asarray(result.scenes[0].mesh.vertex_colors), np.asarray(m["values"]))
    assert [s[0] for s in seen] == list(range(1, result.steps + 1))
    assert min(s[1] for s in seen) == pytest.approx(result.rmse ** 2 * result.n_residuals, rel=1e-6)
    assert all(s[2] >= 0 for s in seen) and max(s[2] for s in seen) > 0
    best = min(seen, key=lambda s: s[1])[3]["vertex_colors"]
    assert isinstance(best, np.ndarray) and best.shape == truth.shape and best.dtype == np.float64
    assert np.allclose(best[count > 0], np.asarray(m["values"])[count > 0], atol=1e-6)


def test_callback_stops_a_vertex_colour_fit(spot_colours):
    """A callback that raises KeyboardInterrupt ends the fit at that step, "interrupted",
    with the best colours seen so far (what the benchmarks use to stop at an error)."""
    starts, targets, truth = spot_colours

    def stop_at_two(step, loss, size, values):
        if step == 2:
            raise KeyboardInterrupt

    result = fitting.fit(starts, targets, "vertex_colors", callback=stop_at_two)
    assert result.status == "interrupted" and result.steps == 2, (result.status, result.steps, result.message)
    assert not result.converged and result.rmse < result.initial_rmse
    count = np.asarray(result.maps["vertex_colors"]["coverage"])
    assert np.all(np.isfinite(np.asarray(result.maps["vertex_colors"]["values"])))
    assert count.sum() > 0


def test_small_weights_do_not_stop_a_fit_at_the_rounding_floor(spot_colours):
    """A map fit stops once its loss is at float rounding's floor, weighted as its
    residuals are: weights of 1e-8 scale the loss by 1e-8, and the fit still runs on to
    the solver's own convergence (an unweighted floor would stop it after its first
    real step)."""
    starts, targets, truth = spot_colours
    tiny = [np.full(t.shape[:2], 1e-8) for t in targets]
    result = fitting.fit(starts, targets, "vertex_colors", weights=tiny)
    m = result.maps["vertex_colors"]
    count = np.asarray(m["coverage"])
    err = np.abs(np.asarray(m["values"])[:, :3] - truth[:, :3])
    assert result.converged and result.steps > 3 and "rounding" not in result.message, (result.steps,
                                                                                        result.message)
    assert np.median(err[count >= 3]) <= 1e-2, np.median(err[count >= 3])  # (tiny weights: the solver's
    # absolute tolerances end it sooner than unweighted, at 4.6e-3 here against 1.8e-3)


def test_coarse_to_fine_from_a_material_without_a_map(views48):
    """A material without a map starts from 1x1 (its diffuse colour) and doubles while the
    images support it, up to map_size (2 here: one doubling; each level is a fit with
    programs of its own)."""
    true_scenes, targets, starts, truth = views48
    plain = []
    for s in starts:
        s = eqx.tree_at(lambda x: x.material.diffuse_map, s, (None,), is_leaf=lambda x: x is None)
        diffuse = np.array(s.material.diffuse)
        diffuse[0, :3] = 0.5
        plain.append(eqx.tree_at(lambda x: x.material.diffuse, s, jax.device_put(diffuse)))
    shapes = []
    result = fitting.fit(plain, targets, "kd_map", map_size=2,
                         callback=lambda step, loss, size, values: shapes.append((step, values[MAP].shape)))
    m = result.maps[MAP]
    sizes = [level["size"] for level in m["levels"]]
    assert sizes[0] == [1, 1] and all(b[0] == 2 * a[0] for a, b in zip(sizes, sizes[1:]))
    assert m["size"] == [2, 2] and len(sizes) == 2, m["levels"]
    rmses = [level["rmse"] for level in m["levels"]]
    assert all(b < a for a, b in zip(rmses, rmses[1:])) and result.rmse < 0.6 * result.initial_rmse, rmses
    # The fit's start is the 1x1 level's (a fit held at 1x1 starts from the same images),
    # its steps every level's.
    one = fitting.fit(plain, targets, "kd_map", map_size=1)
    assert result.initial_rmse == one.initial_rmse > rmses[0], (result.initial_rmse, one.initial_rmse, rmses)
    assert result.steps == sum(level["steps"] for level in m["levels"]) and result.steps > one.steps
    # The callback is called at every level, its steps counted from 1 at each.
    assert shapes == [(k, (1, 1, 4)) for k in range(1, one.steps + 1)] + [
        (k, (2, 2, 4)) for k in range(1, m["levels"][1]["steps"] + 1)], shapes
    assert "coarse to fine" in result.message
    assert np.asarray(result.scenes[0].material.diffuse)[0, :3].tolist() == [1.0, 1.0, 1.0]


def test_map_with_scalar_parameters(recovered):
    """kd_map with ks: both fitted in one solve, the scalar reported as today's are."""
    result, truth, _, ks = recovered
    assert result.converged, result.message
    assert np.allclose(result.params["materials.spot.specular"], ks, atol=1e-3), result.params
    assert all(np.isfinite(result.stderr["materials.spot.specular"]))
    median, p95, _, _ = texture_fit.errors(result, truth)
    assert median <= 2e-3 and p95 <= 2e-2, (median, p95)


def test_smoothness_prior_is_off_by_default_and_reported_when_on(recovered, views48):
    result, _, _, _ = recovered
    assert "smoothness" not in result.maps[MAP] and not any("smoothness" in w for w in result.warnings)
    _, targets, starts, truth = views48
    smooth = fitting.fit(starts, targets, MAP, map_smoothness=1e-4)
    assert smooth.maps[MAP]["smoothness"]["weight"] == 1e-4
    assert any("smoothness prior" in w for w in smooth.warnings)
    assert smooth.rmse < 0.1 * smooth.initial_rmse
    with pytest.raises(fitting.FitError, match="map_smoothness"):
        fitting.fit(starts, targets, MAP, map_smoothness=-1.0)


# -- vertex colours in gouraud shading: lit per vertex, clamped, then interpolated --------

def _ball(tmp_path, n_lat=6, n_lon=10):
    """A small UV sphere (radius 1) written as an OBJ with `v x y z r g b` colours."""
    rows = [(0.0, 1.0, 0.0)]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        rows += [(np.sin(th) * np.cos(2 * np.pi * k / n_lon), np.cos(th), np.sin(th) * np.sin(2 * np.pi * k / n_lon))
                 for k in range(n_lon)]
    rows.append((0.0, -1.0, 0.0))
    ring = lambda i, k: 1 + (i - 1) * n_lon + k % n_lon
    faces = [(0, ring(1, k + 1), ring(1, k)) for k in range(n_lon)]
    for i in range(1, n_lat - 1):
        for k in range(n_lon):
            faces += [(ring(i, k), ring(i, k + 1), ring(i + 1, k)), (ring(i, k + 1), ring(i + 1, k + 1), ring(i + 1, k))]
    last = len(rows) - 1
    faces += [(last, ring(n_lat - 1, k), ring(n_lat - 1, k + 1)) for k in range(n_lon)]
    path = tmp_path / "ball.obj"
    path.write_text("".join(f"v {x:.9g} {y:.9g} {z:.9g} 0.5 0.5 0.5\n" for x, y, z in rows)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    return path


def _ball_dicts(path, light=(0.3, 0.5, 1.0, 0.0), diffuse=0.8):
    """Scene files of four 32x32 gouraud views of the ball at `path`."""
    return [{"image": {"width": 32, "height": 32}, "shading": "gouraud",
             "camera": {"eye": eye, "target": [0, 0, 0], "fovy_deg": 40, "near": 1, "far": 10},
             "mesh": {"path": str(path)},
             "light_model": {"ambient": [0.2, 0.2, 0.2, 1]},
             "lights": [{"position": list(light), "diffuse": [diffuse] * 3 + [1], "specular": [0, 0, 0, 1]}],
             "material": {"ambient": [0.5, 0.5, 0.5, 1], "diffuse": [0.5, 0.5, 0.5, 1], "specular": [0, 0, 0, 1]}}
            for eye in ([0, 1.5, 4], [3.5, 1.0, -2], [-3.5, -1.0, -2], [0, -3, 2.5])]


def _ball_views(tmp_path, **light):
    path = _ball(tmp_path)
    return [jp.scene_from_dict(d, base_dir=str(tmp_path), source="test ball") for d in _ball_dicts(path, **light)]


def _coloured(scene, colors):
    return eqx.tree_at(lambda x: x.mesh.vertex_colors, scene, jax.device_put(np.asarray(colors, np.float32)))


def _ball_truth(scene):
    vertices = np.asarray(scene.mesh.vertices, np.float64)
    truth = np.ones((vertices.shape[0], 4), np.float32)
    truth[:, :3] = 0.2 + 0.6 * (vertices + 1) / 2  # lit at most (0.2 + 0.8) * 0.8: never clamps
    return truth


@pytest.fixture(scope="module")
def ball_fit(tmp_path_factory):
    views = _ball_views(tmp_path_factory.mktemp("ball"))
    truth = _ball_truth(views[0])
    targets = [np.asarray(jp.render(_coloured(s, truth)), np.float64) for s in views]
    return truth, fitting.fit(views, targets, "vertex_colors")


def test_recovers_vertex_colours_in_gouraud_shading(ball_fit):
    """Gouraud (glColorMaterial(GL_AMBIENT_AND_DIFFUSE)): each vertex's colour is lit at
    the vertex, clamped, then interpolated; from grey, four views of a small ball give
    back its vertex colours."""
    truth, result = ball_fit
    assert result.converged, result.message
    m = result.maps["vertex_colors"]
    count, values = np.asarray(m["coverage"]), np.asarray(m["values"])
    err = np.abs(values[:, :3] - truth[:, :3])
    seen = count > 0
    assert seen.sum() >= 0.9 * seen.size, count
    assert np.max(err[seen]) <= 1e-4, np.max(err[seen])  # reached: ~2e-6
    assert not any("no effect" in u for u in result.unidentified), result.unidentified
    assert result.rmse < 1e-4 * result.initial_rmse + 1e-6, (result.rmse, result.initial_rmse)
    assert np.all(values[~seen, :3] == np.float32(0.5))  # kept at the start: never invented
    assert np.all(np.isfinite(np.asarray(m["stderr"])[seen]))


def test_gouraud_vertex_colour_derivatives(tmp_path):
    """The gouraud vertex-colour fit's derivatives: the residual's forward derivative in
    one vertex's colour against central differences, and the matrix-free diagonal of
    J^T J (one forward product per vertex group) against the dense Jacobian's, also
    where some vertices' lit colours clamp (their entries 0)."""
    from fitting._mapfit import build
    from fitting._maps import _sensitivity
    from fitting._params import resolve

    for diffuse in (0.8, 3.0):  # 3.0: the start's lit colours clamp on the lit side
        views = _ball_views(tmp_path, diffuse=diffuse)  # the views of the fit above: its programs
        truth = _ball_truth(views[0])
        if diffuse > 1:  # targets that never saturate (a censored pixel reads the unclamped colour)
            truth[:, :3] *= 0.25
        targets = [np.asarray(jp.render(_coloured(s, truth)), np.float64) for s in views]
        start = truth.copy()
        start[:, :3] = 0.35 + 0.1 * np.cos(np.arange(truth.shape[0]))[:, None]
        scenes = [_coloured(s, start) for s in views]
        problem, _ = build(scenes, targets, tuple(resolve("vertex_colors", scenes[0])))
        y = problem.initial()
        values = problem.natural(y)
        residual = jax.jit(lambda v, problem=problem: problem.residuals_natural([v]))
        jac = np.asarray(jax.jit(jax.jacfwd(residual))(values[0]), np.float64)
        dense = np.sum(jac[:, :, :3] ** 2, axis=0)  # (V, 3)
        diag, counts = _sensitivity(problem, y)
        diag, seen = np.asarray(diag[0], np.float64), np.asarray(counts[0]) > 0
        assert np.max(np.abs(diag - dense)) <= 1e-5 * np.max(dense), np.max(np.abs(diag - dense))
        assert np.all(dense[~seen] == 0) and seen.sum() > 20
        # Seen vertex channels with no derivative: those whose lit colour clamps.
        assert np.any(dense[seen] == 0) == (diffuse > 1), np.sum(dense[seen] == 0)
        if diffuse > 1:  # reported so by the fit, with a standard error inf
            # (a clamped vertex has no gradient: the solver leaves it where it was)
            result = fitting.fit(scenes, targets, "vertex_colors", max_steps=2)
            stuck = seen & np.any(dense == 0, axis=1)
            assert any(f"{int(stuck.sum())} of {seen.size} vertices are seen only where" in u
                       for u in result.unidentified), result.unidentified
            assert np.all(np.isinf(np.asarray(result.maps["vertex_colors"]["stderr"])[dense == 0]))
            assert np.isinf(result.maps["vertex_colors"]["stderr_p95"])  # not NaN
        if diffuse > 1:
            continue
        # Central differences of the residual in the red of the vertex it depends on most
        # (linear in it: nothing clamps).
        k = int(np.argmax(dense[:, 0]))
        f = lambda x, r=residual, v=values[0], k=k: np.asarray(r(v.at[k, 0].set(x)), np.float64)
        x0, h = float(values[0][k, 0]), 1e-2
        numeric = (f(x0 + h) - f(x0 - h)) / (2 * h)
        assert np.max(np.abs(jac[:, k, 0])) > 0.1
        assert np.max(np.abs(numeric - jac[:, k, 0])) <= 1e-3 * np.max(np.abs(jac[:, k, 0])), \
            np.max(np.abs(numeric - jac[:, k, 0]))


def test_fitted_vertex_colours_are_written_as_an_obj_named_in_the_result(ball_fit, tmp_path):
    """RESULT.json names an OBJ beside it with the fitted vertex colours (`v x y z r g b`),
    written atomically and never over an input; its scene, read back, draws the fit."""
    from fitting._io import write_result, write_vertex_colors
    from fitting._result_scene import load_scene_or_result

    _, result = ball_fit
    out = tmp_path / "RESULT.json"
    write_result(str(out), result)
    record = json.loads(out.read_text())
    name = record["maps"]["vertex_colors"]["file"]
    assert name == "RESULT-vertex-colors.obj" and record["scenes"][0]["mesh"]["path"] == name
    fitted = np.asarray(result.maps["vertex_colors"]["values"])
    rows = [line.split()[1:] for line in (tmp_path / name).read_text().splitlines() if line.startswith("v ")]
    assert np.max(np.abs(np.asarray(rows, np.float64)[:, 3:] - fitted[:, :3])) < 1e-7
    back = load_scene_or_result(str(out))
    assert np.array_equal(np.asarray(back.mesh.vertex_colors)[:, :3], fitted[:, :3].astype(np.float32))
    drawn, fit = (np.asarray(jp.render(s)) for s in (back, result.scenes[0]))
    assert np.max(np.abs(drawn - fit)) < 1e-6
    with pytest.raises(fitting.FitError, match="overwrite an input"):
        write_vertex_colors(str(out), result.scenes[0], inputs=[str(tmp_path / name)])


def test_fit_command_writes_fitted_vertex_colours(ball_fit, tmp_path):
    """`jaxphong fit --free vertex_colors`: RESULT.json and the OBJ it names beside it;
    an OBJ that would replace an input is refused in one line, the input untouched."""
    from test_cli import run

    from fitting._result_scene import load_scene_or_result

    truth, _ = ball_fit
    mesh = _ball(tmp_path)
    args = []
    for i, d in enumerate(_ball_dicts(mesh)):
        (tmp_path / f"view{i}.json").write_text(json.dumps(d))
        scene = jp.load_scene(str(tmp_path / f"view{i}.json"))
        np.save(tmp_path / f"target{i}.npy", np.asarray(jp.render(_coloured(scene, truth)), np.float64))
        args += ["--scene", str(tmp_path / f"view{i}.json"), "--target", str(tmp_path / f"target{i}.npy")]
    r = run("fit", *args, "--free", "vertex_colors", "--out", str(tmp_path / "fit.json"))
    assert r.returncode == 0, r.stderr
    record = json.loads((tmp_path / "fit.json").read_text())
    assert record["maps"]["vertex_colors"]["file"] == "fit-vertex-colors.obj"
    assert (tmp_path / "fit-vertex-colors.obj").exists()
    colours = np.asarray(load_scene_or_result(str(tmp_path / "fit.json")).mesh.vertex_colors)
    assert np.max(np.abs(colours[:, :3] - truth[:, :3])) < 1e-4
    before = mesh.read_text()
    mesh.rename(tmp_path / "R-vertex-colors.obj")
    for i, d in enumerate(_ball_dicts(tmp_path / "R-vertex-colors.obj")):
        (tmp_path / f"view{i}.json").write_text(json.dumps(d))
    r = run("fit", *args, "--free", "vertex_colors", "--out", str(tmp_path / "R.json"))
    assert r.returncode != 0 and "would overwrite an input" in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
        r.stderr
    assert (tmp_path / "R-vertex-colors.obj").read_text() == before and not (tmp_path / "R.json").exists()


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
