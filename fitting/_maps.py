"""Fits of arrays of values: texture maps (texels) and vertex colours, with the scalar
parameters beside them, by Gauss-Newton whose linear solves are conjugate gradients on
the normal equations, matrix-free.

A pixel reads four texels of its material's map (bilinear) or three vertex colours (its
triangle's; its provoking vertex's in flat shading): the Jacobian in those values has at
most four entries a pixel and channel. In phong and flat shading a pixel multiplies what
it reads by its lighting; in gouraud (glColorMaterial(GL_AMBIENT_AND_DIFFUSE)) each
vertex's colour is lit at the vertex, clamped, and the lit colours are interpolated, so
the image is linear in a vertex's colour wherever the vertex's lit colour does not clamp
(where it does, that vertex's derivative is 0: those pixels say nothing of it). Nothing
of size pixels x unknowns is formed: the solver's linear solves use the residual's
linearisation and its transpose (`fitting._normal_cg.NormalCG`), and the report takes the
diagonal of J^T J from the taps (`_sensitivity`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxphong as jp

from ._checks import NOISE_FLOOR, FitError
from ._params import ARRAY_FIELDS, Param, from_unconstrained, to_unconstrained



def is_array(param: Param) -> bool:
    return param.field in ARRAY_FIELDS


class VertexTaps(eqx.Module):
    """Which vertex colours each fitted pixel of a target reads, and their weights.

    Fields:
        index: (N, 3) int vertex indices of the pixel's triangle (phong), or its
            provoking vertex three times (flat);
        weight: (N, 3) perspective-correct barycentrics (phong, gouraud), or (1, 0, 0)
            (flat).

        groups: gouraud only, (V,) int a colouring of the vertices in which no triangle
            has two vertices of one colour (`vertex_groups`), else None.
        slots: gouraud only, (S,) int the mesh vertex of each vertex the target's surface
            lights (it lights those its pixels use, renumbered: `fitting._target`).
        n_groups: static, how many colours `groups` has (0 without).
    """

    index: jax.Array
    weight: jax.Array
    groups: jax.Array | None = None
    slots: jax.Array | None = None
    n_groups: int = eqx.field(static=True, default=0)


class Arrays(eqx.Module):
    """How a `fitting._problem.Problem` with texture maps or vertex colours free maps the
    solver's vector to values: the parameterisation of its `arrays` field.

    Fields:
        taps: per target its `VertexTaps` (with vertex colours free), else None.
        start: per parameter its value at the start in scene units: a map's (h, w, 4)
            texels, the (V, 4) vertex colours, a scalar parameter's values; the fit
            changes the RGB of the first two, never alpha.
        scale: (n,) the unknowns' scale: the solver's y is the unconstrained u times it,
            sqrt(diag(J^T J)) at the start (1 where a value is not seen), so that the
            conjugate gradients see the normal matrix with a unit diagonal (a texel seen by
            one pixel and one seen by a hundred differ by 100 in J^T J).
        smoothness: static, the weight of the smoothness prior on the maps (0: none):
            residuals sqrt(smoothness) * (x_i - x_j) for each pair of neighbouring texels
            (along rows and columns, not across the map's edges), appended to the images'.
    """

    taps: list
    start: list
    scale: jax.Array
    smoothness: float = eqx.field(static=True, default=0.0)

    def sizes(self, params) -> list[int]:
        return [int(np.prod(s.shape[:-1])) * 3 if is_array(p) else int(np.size(s))
                for p, s in zip(params, self.start)]

    def natural(self, params, y: jax.Array) -> list[jax.Array]:
        """The solver's y (n,) -> per parameter its value in scene units (maps and vertex
        colours whole, with their alpha)."""
        u = y / self.scale
        out, at = [], 0
        for p, s, n in zip(params, self.start, self.sizes(params)):
            v = from_unconstrained(p, u[at:at + n])
            if is_array(p):
                v = jnp.concatenate([v.reshape(s.shape[:-1] + (3,)), s[..., 3:]], axis=-1)
            out.append(v)
            at += n
        return out

    def initial(self, params) -> jax.Array:
        parts = [to_unconstrained(p, s[..., :3].reshape(-1) if is_array(p) else s)
                 for p, s in zip(params, self.start)]
        return jnp.concatenate(parts) * self.scale

    def prior(self, params, values, dtype) -> list[jax.Array]:
        """The smoothness prior's residuals, per map its row and column differences."""
        w = jnp.sqrt(jnp.asarray(self.smoothness, dtype))
        return [w * d.ravel() for p, v in zip(params, values) if p.field == "diffuse_map"
                for d in (v[1:, :, :3] - v[:-1, :, :3], v[:, 1:, :3] - v[:, :-1, :3])]


def shaded_vertex_colors(surface, taps: VertexTaps, colors):
    """`surface` (a target's) shading the vertex colours `colors` (V, 4): in gouraud
    shading the vertices' own (it lights vertices), else each fitted pixel's from its
    taps."""
    if surface.shading == "gouraud":
        colors = colors[taps.slots]
    else:
        colors = jnp.sum(taps.weight[..., None] * colors[taps.index], axis=1)
    return eqx.tree_at(lambda s: s.colors, surface, colors.astype(surface.points.dtype))


def get_map(scene: jp.Scene, row: int | None):
    maps = scene.material.diffuse_map
    return maps[row] if isinstance(maps, tuple) else maps


def set_map(scene: jp.Scene, row: int | None, texels) -> jp.Scene:
    """`scene` with material `row`'s map (None: the one material's) holding `texels`."""
    if isinstance(scene.material.diffuse_map, tuple):
        return eqx.tree_at(lambda s: s.material.diffuse_map[row].texels, scene, texels)
    return eqx.tree_at(lambda s: s.material.diffuse_map.texels, scene, texels)


def add_map(scene: jp.Scene, row: int | None, texels, wrap: str = "repeat") -> jp.Scene:
    """`scene` with material `row` given a map of `texels` (h, w, 4), or its map replaced
    by one of another size; its diffuse colour then 1 (the map is the albedo, as an .mtl
    with a map_Kd has it)."""
    texture = jp.Texture(texels, wrap)
    maps = scene.material.diffuse_map
    none = lambda x: x is None
    if scene.material_names is not None:
        n = len(scene.material_names)
        maps = list(maps) if isinstance(maps, tuple) else [maps] * n
        maps[row] = texture
        scene = eqx.tree_at(lambda s: s.material.diffuse_map, scene, tuple(maps), is_leaf=none)
        diffuse = np.array(scene.material.diffuse)
        diffuse[row, :3] = 1.0
    else:
        scene = eqx.tree_at(lambda s: s.material.diffuse_map, scene, texture, is_leaf=none)
        diffuse = np.array(scene.material.diffuse)
        diffuse[:3] = 1.0
    return eqx.tree_at(lambda s: s.material.diffuse, scene, jax.device_put(diffuse.astype(diffuse.dtype)))


def start_values(param: Param, scene: jp.Scene):
    """A parameter's value in `scene`, in scene units (a map's whole texels)."""
    if param.field == "diffuse_map":
        texture = get_map(scene, param.row)
        if texture is None:
            raise FitError(f"{param.name}: the material has no map to start from")
        return jnp.asarray(texture.texels)
    if param.field == "vertex_colors":
        return jnp.asarray(scene.mesh.vertex_colors)
    return param.get(scene)


def vertex_taps(scene: jp.Scene, pixels: np.ndarray, surface: jp.Surface, groups: dict | None = None) -> VertexTaps:
    """The vertex colours the target's `pixels` (flat, top row first) read (see
    `VertexTaps`), from the scene's rasterisation (its gouraud surface has each pixel's
    corners and barycentrics); `surface` is the target's (in gouraud, which vertices it
    lights); `groups` keeps `vertex_groups` by mesh for targets of one mesh."""
    from ._target import pixel_corners

    index, weight = pixel_corners(scene, pixels)
    if scene.shading == "flat":  # the provoking (last) vertex's colour
        index = np.repeat(index[:, 2:], 3, axis=1)
        weight = np.tile(np.array([1.0, 0.0, 0.0], weight.dtype), (index.shape[0], 1))
    if scene.shading == "gouraud":
        n_vertices = int(scene.mesh.vertices.shape[0])
        # The target's surface lights the vertices its pixels use, in their order, padded
        # with the first (`fitting._target._surface`): the same numbering here.
        used = np.flatnonzero(np.bincount(index.reshape(-1), minlength=n_vertices) > 0)
        number = np.zeros(n_vertices, np.int64)
        number[used] = np.arange(used.size)
        if not np.array_equal(number[index], np.asarray(surface.pixel_vertices).reshape(-1, 3)):
            raise FitError("vertex_colors: the target's surface and the rasterisation disagree on the pixels' "
                           "vertices")
        slots = np.concatenate([used, np.full(surface.points.shape[0] - used.size, used[0])])
        faces = np.asarray(scene.mesh.faces)
        key = (n_vertices, faces.shape, faces.tobytes())
        groups = {} if groups is None else groups
        if key not in groups:
            groups[key] = vertex_groups(faces, n_vertices)
        groups = groups[key]
        return VertexTaps(*jax.device_put([index.astype(np.int32), weight, groups, slots.astype(np.int32)]),
                          int(groups.max(initial=0)) + 1)
    return VertexTaps(*jax.device_put([index.astype(np.int32), weight]))


def vertex_groups(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V,) int32 a greedy colouring of the mesh's vertices (in their order) in which the
    three vertices of every triangle differ: a tangent on one colour's vertices reaches
    each pixel through one vertex at most, so one forward product per colour gives every
    pixel's Jacobian entry of each vertex it reads (`_sensitivity`, gouraud). A triangle
    mesh needs at most its largest vertex degree + 1 colours (about 7 for a regular one)."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    keys = np.unique(edges[edges[:, 0] != edges[:, 1]] @ np.array([n_vertices, 1], np.int64))  # sorted pairs
    edges = np.stack(np.divmod(keys, n_vertices), axis=1)
    starts = np.searchsorted(edges[:, 0], np.arange(n_vertices + 1)).tolist()
    # Python lists, not numpy calls per vertex: ~20x faster.
    neighbours, groups = edges[:, 1].tolist(), [-1] * n_vertices
    for v in range(n_vertices):
        taken = {groups[u] for u in neighbours[starts[v]:starts[v + 1]]}
        g = 0
        while g in taken:
            g += 1
        groups[v] = g
    return np.asarray(groups, np.int32)


def _taps(problem, j: int, i: int):
    """(index (N, K), weight (N, K), mine (N,)) of parameter j's entries each fitted pixel
    of target i reads, `mine` where the pixel reads that parameter at all."""
    p, t = problem.params[j], problem.targets[i]
    real = t.weight[:, 0] > 0
    if p.field == "vertex_colors":
        taps = problem.arrays.taps[i]
        return taps.index, taps.weight, real
    texture = get_map(t.scene, p.row)
    h, w = problem.arrays.start[j].shape[:2]
    index, weight = jp.texel_taps((h, w), texture.wrap, t.surface.texcoords)
    idx = t.surface.material_index
    mine = real if idx is None or p.row is None else real & (idx.reshape(-1) == p.row)
    return index, weight, mine


@eqx.filter_jit
def _sensitivity(problem, y):
    """Per parameter, the diagonal of J^T J in scene units (arrays: (h, w, 3) or (V, 3);
    scalars: (k,)) and, for arrays, how many fitted pixels read each entry ((h, w) or (V,)).

    In phong and flat shading and for maps, a pixel's residual in channel c is its shading
    factor times sum_k w_k x_k,c over the entries it reads, so J^T J's diagonal is the
    scatter of w_k^2 times the factor squared; the factor is J times a tangent of ones
    (the weights sum to 1), one forward product per target, never a column per unknown.
    In gouraud shading each vertex has its own factor (its lighting, 0 where its lit
    colour clamps): `_gouraud_entries` takes a forward product per vertex colour group."""
    values = problem.natural(y)
    diag, counts = [], []
    for j, (p, v) in enumerate(zip(problem.params, values)):
        if is_array(p):
            ones = jnp.zeros_like(v).at[..., :3].set(1.0)
            total = jnp.zeros((int(np.prod(v.shape[:-1])), 3), v.dtype)
            count = jnp.zeros(total.shape[:1], jnp.int32)
            for i in range(len(problem.targets)):
                f = lambda x, i=i: problem.target_residual(x, i).reshape(-1, 3)
                index, weight, mine = _taps(problem, j, i)
                taps = problem.arrays.taps[i] if p.field == "vertex_colors" else None
                if taps is not None and taps.groups is not None:
                    entries = _gouraud_entries(f, values, j, ones, taps)
                    squares = jnp.where(mine[:, None, None], entries * entries, 0.0)
                else:
                    tangent = [ones if k == j else jnp.zeros_like(x) for k, x in enumerate(values)]
                    factor = jax.jvp(f, (values,), (tangent,))[1]
                    w2 = jnp.where(mine[:, None], weight * weight, 0.0)
                    squares = w2[..., None] * (factor * factor)[:, None, :]
                total = total.at[index.reshape(-1)].add(squares.reshape(-1, 3))
                count = count.at[index.reshape(-1)].add(((weight > 0) & mine[:, None]).reshape(-1).astype(jnp.int32))
            diag.append(total.reshape(v.shape[:-1] + (3,)))
            counts.append(count.reshape(v.shape[:-1]))
        else:
            basis = jnp.eye(v.size, dtype=v.dtype)

            def column(e, j=j):
                tangent = [e.reshape(x.shape) if k == j else jnp.zeros_like(x) for k, x in enumerate(values)]
                return jax.jvp(problem.residuals_natural, (values,), (tangent,))[1]
            cols = jax.vmap(column)(basis)
            diag.append(jnp.sum(cols * cols, axis=1))
            counts.append(None)
    return diag, counts


def _gouraud_entries(f, values, j, ones, taps: VertexTaps):
    """(N, 3, 3) d residual (pixel, channel) / d the colour of each of the pixel's three
    vertices, in gouraud shading: for each group of `taps.groups` one forward product of
    the residual `f` with a tangent of ones on the group's vertices (parameter j of
    `values`); a pixel's triangle has at most one vertex in a group, so what reaches the
    pixel is that vertex's entry alone."""
    group_of_tap = taps.groups[taps.index]  # (N, 3)
    entries = jnp.zeros(taps.index.shape + (3,), ones.dtype)
    for g in range(taps.n_groups):
        on = ones * (taps.groups == g).astype(ones.dtype)[:, None]
        tangent = [on if k == j else jnp.zeros_like(x) for k, x in enumerate(values)]
        column = jax.jvp(f, (values,), (tangent,))[1]  # (N, 3)
        entries = jnp.where((group_of_tap == g)[..., None], column[:, None, :], entries)
    return entries


@eqx.filter_jit
def _scalar_jacobian(problem, y):
    """(N, k) d residuals / d the scalar parameters (scene units), the arrays held."""
    values = problem.natural(y)
    cols = []
    for j, (p, v) in enumerate(zip(problem.params, values)):
        if is_array(p):
            continue
        def column(e, j=j):
            tangent = [e.reshape(x.shape) if k == j else jnp.zeros_like(x) for k, x in enumerate(values)]
            return jax.jvp(problem.residuals_natural, (values,), (tangent,))[1]
        cols.append(jax.vmap(column)(jnp.eye(v.size, dtype=v.dtype)))
    return jnp.concatenate(cols, axis=0).T


@eqx.filter_jit
def _slopes(problem, y):
    """d value / d u of every unknown (n,): the transforms are elementwise."""
    u = y / problem.arrays.scale
    out, at = [], 0
    for p, n in zip(problem.params, problem.sizes()):
        out.append(jax.vmap(jax.grad(lambda x, p=p: from_unconstrained(p, x)))(u[at:at + n]))
        at += n
    return jnp.concatenate(out)


def noise_level(noise: float | None) -> float:
    return max(noise if noise is not None else NOISE_FLOOR, NOISE_FLOOR)
