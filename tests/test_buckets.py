"""Shape buckets: padding that changes no value, and compiled programs shared across meshes."""

import equinox as eqx
import jax
import numpy as np
import trimesh

import compiled
import fitting
import jaxphong as jp

from scenes import make


def test_the_ladder_rounds_up_by_at_most_half():
    sizes = [jp.bucket_size(n) for n in range(1, 5000)]
    assert all(b >= n for n, b in zip(range(1, 5000), sizes))
    assert all(b <= max(16, 1.5 * n) for n, b in zip(range(1, 5000), sizes))
    assert sizes == sorted(sizes)
    rungs = sorted(set(sizes))
    assert rungs[:8] == [16, 24, 32, 48, 64, 96, 128, 192]
    assert all(jp.bucket_size(r) == r for r in rungs)


def test_a_padded_mesh_renders_the_same_image_and_gradient():
    # Gouraud is the shading that lights every vertex, the padded ones too. The images
    # are equal exactly as users' programs compile; that is shown by test_render.py's
    # test_jit_and_eager_agree, in all three shadings (eager `render` pads every mesh,
    # `jp.jit(render)` does not), so here they are compared under the suite's options
    # (`compiled.assert_same_pixels`), which compile in a third of the time.
    scene = make("suzanne", "several", "gouraud", size=(64, 48))
    padded = jp.pad_scene(scene)
    assert padded.mesh.faces.shape[0] == jp.bucket_size(scene.mesh.faces.shape[0]) > scene.mesh.faces.shape[0]
    assert padded.mesh.vertices.shape[0] == jp.bucket_size(scene.mesh.vertices.shape[0])
    render = jp.jit(jp.render)
    compiled.assert_same_pixels(render(padded), render(scene))
    # The gradients to float32 rounding.

    def loss(material, s):
        return jax.numpy.sum(jp.render(s.replace(material=material)) ** 2)
    grad = jp.jit(jax.grad(loss))
    g, gp = grad(scene.material, scene), grad(padded.material, padded)
    for x, y in zip(jax.tree.leaves(g), jax.tree.leaves(gp)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-6, atol=0)


def test_padding_a_fit_changes_no_value():
    # Gouraud: both paddings, of the pixels and of the vertices they use.
    truth = make("spot", "point", "gouraud", size=(64, 48))
    target = np.asarray(jp.render(truth))
    # Noise, so that the standard errors are set by it, not by float rounding.
    noisy = target.copy()
    noisy[..., :3] = np.clip(target[..., :3] + np.random.default_rng(1).normal(0, 0.01, target[..., :3].shape), 0, 1)
    guess = truth.replace(material=jp.Material(ambient=truth.material.ambient, diffuse=[0.4, 0.4, 0.4, 1],
                                               specular=[0.3, 0.3, 0.3, 1], shininess=10.0))
    exact = fitting.make_target(guess, target, buckets=False)
    padded = fitting.make_target(guess, target)
    n = int(exact.count)
    # Padded: a slot for each of the image's 64 x 48 pixels, whatever the count.
    assert exact.pixels.shape[0] == n and padded.pixels.shape[0] == 64 * 48 > n
    np.testing.assert_array_equal(np.asarray(padded.weight)[n:], 0)
    results = [fitting.fit(guess, noisy, "kd,ks,shininess", noise=0.01, buckets=b) for b in (False, True)]
    for a, b in zip(*(r.params.values() for r in results)):
        np.testing.assert_allclose(b, a, rtol=2e-5)
    # (Step counts may differ: the padding changes the order of float sums, and near the
    # optimum that decides whether a last step is accepted.)
    assert results[0].n_residuals == results[1].n_residuals == 3 * n
    for a, b in zip(*(r.stderr.values() for r in results)):
        np.testing.assert_allclose(b, a, rtol=1e-4)
    np.testing.assert_allclose(results[1].rmse, results[0].rmse, rtol=1e-5)
    assert results[0].ok and results[1].ok


def _sphere_scene(count, radius):
    sphere = trimesh.creation.uv_sphere(radius=radius, count=count)
    base = make("spot", "point", "phong", size=(64, 48))
    mesh = jp.Mesh(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    camera = jp.Camera(eye=[0, 0, 3], target=[0, 0, 0], fovy_deg=40, near=0.5, far=10)
    return base.replace(mesh=mesh, camera=camera, mesh_path=None)


def _compilations(during):
    """How many XLA compilations `during()` makes (and its value)."""
    events = []
    listener = lambda event, seconds, **kw: events.append(event) \
        if event == "/jax/core/compile/backend_compile_duration" else None
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        value = during()
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    return len(events), value


def test_five_meshes_in_one_bucket_compile_the_fit_once():
    # Five different meshes (triangle and vertex counts) and sizes on screen, whose counts
    # of triangles, vertices and covered pixels fall in one bucket each.
    scenes = [_sphere_scene(c, r) for c, r in [((27, 29), 0.75), ((25, 33), 0.76), ((29, 31), 0.77),
                                                ((27, 35), 0.78), ((25, 39), 0.79)]]
    render = jp.render  # eager: bucketed, one compiled visibility and shading for all five
    targets = [np.asarray(render(s)) for s in scenes]
    sizes = {(jp.bucket_size(s.mesh.faces.shape[0]), jp.bucket_size(s.mesh.vertices.shape[0]),
              jp.bucket_size(int((t[..., 3] > 0).sum()))) for s, t in zip(scenes, targets)}
    assert len(sizes) == 1, sizes
    assert len({s.mesh.faces.shape[0] for s in scenes}) == 5
    assert len({int((t[..., 3] > 0).sum()) for t in targets}) == 5

    per_fit = []
    for scene, target in zip(scenes, targets):
        guess = scene.replace(material=jp.Material(diffuse=[0.3, 0.5, 0.4, 1], specular=[0.2, 0.2, 0.2, 1],
                                                   shininess=12.0))
        n, result = _compilations(lambda: fitting.fit(guess, target, "kd,ks,shininess"))
        per_fit.append(n)
        assert result.converged, result.message
    # The first fit compiles visibility, the step, the Jacobian...; the other four nothing.
    assert per_fit[0] > 0 and per_fit[1:] == [0, 0, 0, 0], per_fit


def test_a_new_camera_material_and_pixel_count_compile_no_fit_program():
    # One mesh, two cameras: covered-pixel counts on different rungs of the bucket ladder
    # (which once keyed the fit's programs), and different materials. The second fit
    # compiles nothing: its programs are keyed by the image size, not by the count.
    first = make("spot", "point", "phong", size=(64, 48))
    near = first.replace(camera=eqx.tree_at(lambda c: c.fovy_deg, first.camera, jax.numpy.asarray(25.0)))
    targets = [np.asarray(jp.render(s)) for s in (first, near)]
    counts = [int((t[..., 3] > 0).sum()) for t in targets]
    assert jp.bucket_size(counts[0]) != jp.bucket_size(counts[1]), counts
    guesses = [s.replace(material=jp.Material(ambient=s.material.ambient, diffuse=d, specular=[0.2, 0.2, 0.2, 1],
                                              shininess=12.0))
               for s, d in ((first, [0.3, 0.5, 0.4, 1]), (near, [0.6, 0.2, 0.3, 1]))]
    per_fit = []
    for guess, target in zip(guesses, targets):
        n, result = _compilations(lambda: fitting.fit(guess, target, "kd,ks,shininess"))
        per_fit.append(n)
        assert result.ok, result.message
    # (The first may compile nothing either: every fit of this image size, shading and
    # free set shares its programs, and earlier tests may have fitted one.)
    assert per_fit[1] == 0, per_fit


def _program_key(scene):
    """What `jax.jit` keys a compiled program by, of a scene argument."""
    return jax.tree.structure(scene), [(x.shape, x.dtype, x.weak_type, x.committed) for x in jax.tree.leaves(scene)]


def test_a_guess_set_from_python_numbers_and_a_fitted_scene_reuse_the_truths_programs():
    truth = make("spot", "point", "phong", size=(64, 48))
    target = np.asarray(jp.render(truth))
    # `jnp.asarray(12.0)` is weakly typed; JAX would key a second program by that.
    material = eqx.tree_at(lambda m: (m.diffuse, m.shininess), truth.material,
                           (jax.numpy.array([0.3, 0.5, 0.4, 1.0]), jax.numpy.asarray(12.0)))
    guess = truth.replace(material=material)
    assert _program_key(guess) == _program_key(truth)
    assert _compilations(lambda: jp.render(guess))[0] == 0
    result = fitting.fit(guess, target, "kd,shininess")
    assert result.ok, result.message
    # The fitted scene keeps the guess's terms (a point light without a spot cone:
    # `simplify` would drop the cone, which the fit compiles without).
    assert not jp.simplify(truth).terms.spot and result.scenes[0].terms == truth.terms
    assert _program_key(result.scenes[0]) == _program_key(truth)
    n, image = _compilations(lambda: np.asarray(jp.render(result.scenes[0])))
    assert n == 0
    np.testing.assert_allclose(image, target, atol=1e-4)
