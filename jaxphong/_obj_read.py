"""Reading Wavefront OBJ files into arrays (`_read_obj`), in NumPy only: the command line
reads a scene's meshes with it before JAX is loaded (`check_obj`), and `jaxphong._obj`
makes the `Mesh` of what it read. The renderer's pipeline never imports this module."""

from __future__ import annotations

import os
import re
import stat
from typing import Iterator, NamedTuple, NoReturn

import numpy as np

from ._errors import MeshError
from ._file_identity import file_identity as _identity

# --- Reading OBJ files -------------------------------------------------------------------
#
# Our own parser rather than trimesh's (see `load_obj`): polygon meshes need only the
# v/vt/vn/f statements, and trimesh returned all-quad files untriangulated, split quads as
# (0,1,2),(2,3,0) instead of a fan, counted negative indices back from the end of the file
# instead of from the face's line, read index 0 as the last vertex, and averaged normal
# *indices* where faces disagree about a vertex's normal. Importing it also took ~0.5 s.

_MAX_VERTICES = int(np.iinfo(np.int32).max)  # Mesh.faces is int32
_MAX_COORDINATE = float(np.finfo(np.float32).max)  # vertices reach the device as float32
_IGNORED = frozenset({
    "o", "g", "s", "mg", "l", "p", "vp", "lod", "maplib", "usemap", "bevel",
    "c_interp", "d_interp", "shadow_obj", "trace_obj", "ctech", "stech",
})  # names, groups, smoothing groups, points and lines: nothing a triangle mesh is made of
_FREE_FORM = frozenset({
    "cstype", "deg", "bmat", "step", "curv", "curv2", "surf", "parm", "trim", "hole", "scrv",
    "sp", "end", "con",
})  # curves and surfaces: dropping them silently would render a different model
_COMMENT = re.compile(r"(?:^|(?<=\s))#")  # a '#' that starts a word; 'usemtl mat#1' keeps its name


class _ObjData(NamedTuple):
    """What an OBJ file holds, triangulated; all indices 0-based.

    Fields:
        vertices: (V, 3) float64 positions: the file's `v` in order, then copies of those whose
            corners give different normals (see `_split_by_normal`).
        faces: (F, 3) int64 fans (0,1,2),(0,2,3),... of the file's polygons, in file order.
        normals: (V, 3) float64 unit-or-zero normals from the file's `vn`, or None unless
            every face corner gives one.
        face_groups: (F,) int64 index into `group_names` of the `usemtl` in force at each
            triangle's face; -1 before the first `usemtl`.
        group_names: the `usemtl` names, in order of first use.
        mtllibs: (line, file name) of each `mtllib` library named, in order.
        group_lines: the line of each group name's first `usemtl`.
        texcoords: (T, 2) float64 (u, v) of the file's `vt` (v = 0 where a `vt` gives only
            u), or None unless every face corner gives a `vt`.
        face_texcoords: (F, 3) int64 the `vt` of each triangle's corners, or None.
        vertex_colors: (V, 3) float64 the `v x y z r g b` colours (copies of a vertex share
            its colour), or None unless every `v` gives one.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    face_groups: np.ndarray
    group_names: tuple[str, ...]
    mtllibs: tuple[tuple[int, str], ...] = ()
    group_lines: tuple[int, ...] = ()
    texcoords: np.ndarray | None = None
    face_texcoords: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None


def _fail(path: str, line: int | None, problem: str) -> NoReturn:
    where = path if line is None else f"{path}:{line}"
    raise MeshError(f"{where}: {problem}")


def _show(token: str, limit: int = 40) -> str:
    """`token` quoted for a one-line message, cut to `limit` characters: control characters
    escaped as repr does, and bytes that were not UTF-8 (kept as surrogates) shown as \\xNN."""
    shown = "".join(
        f"\\x{ord(c) - 0xDC00:02x}" if "\udc80" <= c <= "\udcff" else repr(c)[1:-1] for c in token[:limit]
    )
    return f"'{shown}{'...' if len(token) > limit else ''}'"


def _read_text(path: str) -> str:
    """The text of the file at `path`, or MeshError saying why there is none.

    Bytes that are not UTF-8 are kept as surrogates (they can only matter in names and
    comments: in a number they make it "not a number").
    """
    try:
        info = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            _fail(path, None, "mesh file not found (a symbolic link to a missing file)")
        _fail(path, None, "mesh file not found")
    except (OSError, ValueError) as e:  # a symlink loop, a file used as a folder, a NUL byte
        _fail(path, None, f"cannot open mesh file ({getattr(e, 'strerror', None) or e})")
    if stat.S_ISDIR(info.st_mode):
        _fail(path, None, "is a directory, not a mesh file")
    if not stat.S_ISREG(info.st_mode):  # a pipe or a device could block or never end
        _fail(path, None, "is not a regular file")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        _fail(path, None, f"cannot read mesh file ({e.strerror or e})")
    text = data.decode("utf-8", errors="surrogateescape")
    if text.startswith("\ufeff"):  # a byte-order mark, as some Windows tools write
        text = text[1:]
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _cut_comment(line: str) -> str:
    m = _COMMENT.search(line)
    return line if m is None else line[: m.start()]


def _statements(text: str) -> Iterator[tuple[int, str]]:
    """(line number, text) of each statement of OBJ `text`, blank ones included.

    Comments are cut first, so a comment ending in `\\` continues nothing; then a line
    ending in `\\` continues on the next, and the statement takes its first line's number.
    """
    lines = text.split("\n")
    cut, join = "#" in text, "\\" in text
    i, n = 0, len(lines)
    while i < n:
        start, line = i + 1, lines[i]
        i += 1
        if cut and "#" in line:
            line = _cut_comment(line)
        while join and line.rstrip().endswith("\\"):
            line = line.rstrip()[:-1]
            if i < n:  # a '\' on the last line continues onto nothing: dropped
                following = lines[i]
                i += 1
                line += " " + (_cut_comment(following) if cut and "#" in following else following)
        yield start, line


class _Tokens:
    """Number tokens of many statements, to be converted at once; each one's line is kept
    for the error message."""

    __slots__ = ("tokens", "lines", "counts")

    def __init__(self):
        self.tokens: list[str] = []
        self.lines: list[int] = []  # per statement
        self.counts: list[int] = []  # tokens per statement

    def add(self, line: int, tokens: list[str]) -> None:
        self.tokens.extend(tokens)
        self.lines.append(line)
        self.counts.append(len(tokens))

    def token_lines(self) -> np.ndarray:
        """(N,) the line of each token."""
        return np.repeat(np.asarray(self.lines, dtype=np.int64), self.counts)


def _number(token: str, kind: type):
    """`kind(token)` (int or float) for a plain ASCII number, else None. Python also takes
    '1_000' and non-ASCII digits, which no OBJ reader would."""
    if not token.isascii() or "_" in token:
        return None
    try:
        return kind(token)
    except ValueError:
        return None


def _convert(tokens: list[str], dtype) -> np.ndarray | None:
    """(N,) `tokens` as `dtype` in one pass, or None if some token is not a plain number."""
    joined = " ".join(tokens)
    if not joined.isascii() or "_" in joined:
        return None
    try:
        return np.array(tokens, dtype=dtype)
    except (ValueError, OverflowError):
        return None


def _floats(path: str, pool: _Tokens, what: str, limit: float = np.inf) -> np.ndarray:
    """(N,) float64 values of `pool`'s tokens, each finite and at most `limit` in magnitude.

    Raises:
        MeshError: at the line of the first token that is not such a number.
    """
    values = _convert(pool.tokens, np.float64)
    if values is not None and np.all(np.isfinite(values)) and np.all(np.abs(values) <= limit):
        return values
    # Something is wrong: find the first bad token, slowly, to name it and its line.
    for i, token in enumerate(pool.tokens):
        value = _number(token, float)
        if value is None:
            problem = "is not a number"
        elif not np.isfinite(value):
            problem = "is not a finite number"
        elif abs(value) > limit:
            problem = f"is too large (float32 holds at most {limit:.3g})"
        else:
            continue
        _fail(path, int(pool.token_lines()[i]), f"{what} {_show(token)} {problem}")
    _fail(path, None, f"cannot read the {what}s")  # not reached: one of the tokens is bad


def _indices(path, tokens, lines, defined, total, what, plural) -> np.ndarray:
    """(N,) 0-based indices of OBJ index tokens: 1-based, or negative (counted back from the
    latest element defined before the token's line).

    Args:
        tokens: N index tokens.
        lines: (N,) the line of each token.
        defined: (N,) how many elements were defined before each token's line.
        total: how many elements the file defines (a positive index may point forward).
        what, plural: names for the messages ("face", "vertices").

    Raises:
        MeshError: at the line of the first token that is not an integer, is 0, or is out
            of range.
    """
    raw = _convert(tokens, np.int64)
    if raw is None:
        for i, token in enumerate(tokens):
            if _number(token, int) is None:
                _fail(path, int(lines[i]), f"{what} index {_show(token)} is not an integer")
        # Every token is an integer but one overflows int64: it is out of range.
        raw = np.array([max(min(int(t), 2**62), -(2**62)) for t in tokens], dtype=np.int64)
    raw = np.clip(raw, -(2**62), 2**62)  # so that the arithmetic below cannot wrap
    index = np.where(raw > 0, raw - 1, defined + raw)
    bad = (raw == 0) | (index < 0) | (index >= total)
    if not bad.any():
        return index
    i = int(np.argmax(bad))
    if raw[i] == 0:
        problem = f"{what} index 0 is not valid (OBJ indices count from 1, or back from -1)"
    elif raw[i] < 0:
        problem = f"{what} index out of range: {tokens[i]} ({defined[i]} {plural} before this line)"
    else:
        problem = f"{what} index out of range: {tokens[i]} (the file has {total} {plural})"
    _fail(path, int(lines[i]), problem)


def _fan(arity: np.ndarray) -> np.ndarray:
    """Corner ids (T, 3) of the fans of polygons with `arity` (P,) corners each, numbered
    consecutively in file order: (0,1,2),(0,2,3),(0,3,4)... per polygon, as GL_POLYGON
    draws them. The order matters for flat shading, which takes the last vertex's colour."""
    arity = np.asarray(arity, dtype=np.int64)
    first = np.cumsum(arity) - arity  # (P,) each polygon's first corner
    count = arity - 2  # (P,) its triangles
    polygon = np.repeat(np.arange(len(arity)), count)  # (T,)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + 1  # 1..a-2
    base = first[polygon]
    return np.stack([base, base + k, base + k + 1], axis=1)


def _unit(n: np.ndarray) -> np.ndarray:
    """Rows of `n` (N, 3) at unit length; zero rows stay zero."""
    with np.errstate(over="ignore", under="ignore"):  # handled below
        length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
    # A row whose length over- or underflowed (components like 1e300 or 1e-300) still has
    # a direction: scale it to its largest component first.
    odd = ~np.isfinite(length[:, 0]) | ((length[:, 0] <= 1e-12) & np.any(n != 0, axis=1))
    if odd.any():
        scaled = n[odd] / np.abs(n[odd]).max(axis=1, keepdims=True)
        out[odd] = scaled / np.linalg.norm(scaled, axis=1, keepdims=True)
    return out


def _split_vertices(corner_v, corner_key, n_vertices: int):
    """Number the distinct (vertex, key) pairs of face corners as vertices: a vertex keeps
    its index for its first key in corner order, each further key makes a copy numbered
    after the V vertices, in order of first use (as OpenGL draws a vertex once per normal,
    or once per material group).

    Args:
        corner_v: (C,) vertex index of each face corner.
        corner_key: (C, K) what must be the same at every corner of one vertex.
        n_vertices: V, the vertex count (copies are numbered from it).

    Returns:
        corner_new: (C,) each corner's vertex in the new numbering;
        pair_new, pair_corner: (P,) each distinct pair's vertex and its first corner;
        copies: (P - distinct vertices,) the original vertex of each copy, in new order.
    """
    key = np.column_stack([corner_v.astype(np.float64), corner_key])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # the distinct (vertex, key) pairs, in file order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    pair_corner = first[order]
    pair_v = corner_v[pair_corner]
    is_first = np.zeros(len(pair_v), dtype=bool)
    is_first[np.unique(pair_v, return_index=True)[1]] = True
    pair_new = np.where(is_first, pair_v, 0)
    pair_new[~is_first] = n_vertices + np.arange(np.count_nonzero(~is_first))
    return pair_new[rank[inverse.reshape(-1)]], pair_new, pair_corner, pair_v[~is_first]


def _split_by_normal(vertices, corner_v, corner_n):
    """Per-vertex normals from per-corner ones, copying a vertex whose corners disagree
    (`_split_vertices`). A vertex no face uses gets the zero normal.

    Args:
        vertices: (V, 3) positions.
        corner_v: (C,) vertex index of each face corner.
        corner_n: (C, 3) unit-or-zero normal of each face corner.

    Returns:
        vertices (V', 3), corner_v (C,) into them, normals (V', 3), copies (V' - V,) the
        original vertex of each copy.
    """
    corner_new, pair_new, pair_corner, copies = _split_vertices(corner_v, corner_n, len(vertices))
    vertices = np.concatenate([vertices, vertices[copies]])
    normals = np.zeros_like(vertices)
    normals[pair_new] = corner_n[pair_corner]
    return vertices, corner_new, normals, copies


class _ObjReader:
    """Collects one OBJ file's statements as text tokens; `finish` converts and checks them."""

    def __init__(self, path: str):
        self.path = path
        self.v, self.v_extra = _Tokens(), _Tokens()  # x y z; w or r g b (checked, unused)
        self.vn, self.vt = _Tokens(), _Tokens()
        self.corners = _Tokens()  # the v of each face corner, one statement per face
        self.corner_vt: list[str] = []  # the vt given at some corners ...
        self.vt_at: list[int] = []  # ... and which corners (index into corners.tokens)
        self.corner_vn: list[str] = []
        self.vn_at: list[int] = []
        self.usemtl_lines: list[int] = []
        self.usemtl_groups: list[int] = []  # index into group_names
        self.group_names: dict[str, int] = {}
        self.group_lines: list[int] = []
        self.mtllibs: list[tuple[int, str]] = []

    def read(self, statements: Iterator[tuple[int, str]]) -> None:
        for line, text in statements:
            words = text.split()
            if not words:
                continue
            key = words[0]
            if key == "v":
                self._vertex(line, words)
            elif key == "f" or key == "fo":  # 'fo' is the spec's old spelling of 'f'
                self._face(line, text, words)
            elif key == "vn":
                self._coordinates(line, words, self.vn, (3,), "normal with", "nx ny nz")
            elif key == "vt":
                self._coordinates(line, words, self.vt, (1, 2, 3), "texture coordinate with", "u [v [w]]")
            elif key == "usemtl":
                self._usemtl(line, text, words)
            elif key == "mtllib":
                # Names are separated by spaces (the spec); one with spaces is read whole
                # when the line names no other.
                names = words[1:]
                if not names:
                    _fail(self.path, line, "mtllib without a file name")
                self.mtllibs += [(line, n) for n in names]
            elif key in _IGNORED:
                pass
            elif key in _FREE_FORM:
                _fail(self.path, line, f"free-form geometry ({key}) is not supported, only polygons")
            else:
                _fail(self.path, line, f"unknown statement {_show(key)} (is this an OBJ file?)")

    def _vertex(self, line: int, words: list[str]) -> None:
        n = len(words) - 1
        if n != 3 and n != 4 and n != 6:
            _fail(self.path, line, f"vertex with {n} numbers (expected x y z, x y z w or x y z r g b)")
        self.v.add(line, words[1:4])
        if n > 3:
            self.v_extra.add(line, words[4:])

    def _coordinates(self, line, words, pool, counts, what, expected) -> None:
        if len(words) - 1 not in counts:
            _fail(self.path, line, f"{what} {len(words) - 1} numbers (expected {expected})")
        pool.add(line, words[1:])

    def _face(self, line: int, text: str, words: list[str]) -> None:
        refs = words[1:]
        if len(refs) < 3:
            _fail(self.path, line, f"face with {len(refs)} vertices (a face needs at least 3)")
        if "/" in text:
            refs = self._split_corners(line, refs)
        self.corners.add(line, refs)

    def _split_corners(self, line: int, refs: list[str]) -> list[str]:
        """The v of each corner `v`, `v/vt`, `v//vn` or `v/vt/vn`; vt and vn are recorded."""
        first = len(self.corners.tokens)
        vs = []
        for k, ref in enumerate(refs):
            parts = ref.split("/")
            if not parts[0] or not parts[-1] or len(parts) > 3:  # '/1', '1/', '1//', '1/2/3/4'
                _fail(self.path, line, f"bad face vertex {_show(ref)} (expected v, v/vt, v//vn or v/vt/vn)")
            vs.append(parts[0])
            if len(parts) > 1 and parts[1]:
                self.corner_vt.append(parts[1])
                self.vt_at.append(first + k)
            if len(parts) == 3:
                self.corner_vn.append(parts[2])
                self.vn_at.append(first + k)
        return vs

    def _usemtl(self, line: int, text: str, words: list[str]) -> None:
        name = text.split(None, 1)[1].strip() if len(words) > 1 else ""
        if not name:
            _fail(self.path, line, "usemtl without a material name")
        self.usemtl_lines.append(line)
        if name not in self.group_names:
            self.group_lines.append(line)
        self.usemtl_groups.append(self.group_names.setdefault(name, len(self.group_names)))

    def finish(self) -> _ObjData:
        path = self.path
        vertices = _floats(path, self.v, "vertex coordinate", _MAX_COORDINATE).reshape(-1, 3)
        coloured = len(self.v_extra.lines) == len(self.v.lines) and set(self.v_extra.counts) == {3}
        extra = _floats(path, self.v_extra, "vertex coordinate", _MAX_COORDINATE if coloured else np.inf)
        colors = None
        if coloured:
            colors = extra.reshape(-1, 3)  # every vertex `v x y z r g b` (MeshLab's colours)
        file_normals = _floats(path, self.vn, "normal component").reshape(-1, 3)
        vt = _floats(path, self.vt, "texture coordinate", _MAX_COORDINATE)
        counts = np.asarray(self.vt.counts, np.int64)
        starts = np.cumsum(counts) - counts
        file_uv = np.zeros((len(counts), 2))  # u [v [w]]: v = 0 when absent, w unused
        file_uv[:, 0] = vt[starts]
        two = counts >= 2
        file_uv[two, 1] = vt[starts[two] + 1]
        if not self.corners.lines:
            _fail(path, None, "no faces found (an empty mesh)")
        if len(vertices) > _MAX_VERTICES:
            _fail(path, None, f"{len(vertices)} vertices, more than int32 face indices can address")
        arity = np.asarray(self.corners.counts, dtype=np.int64)
        lines = self.corners.token_lines()
        # How many v, vt, vn came before each corner's line, for negative indices. Each
        # statement has a line of its own, and the pools' lines ascend.
        defined = np.stack([np.searchsorted(p.lines, lines) for p in (self.v, self.vt, self.vn)], axis=1)
        corner_v = _indices(path, self.corners.tokens, lines, defined[:, 0], len(vertices),
                            "face", "vertices")
        vt_at = np.asarray(self.vt_at, dtype=np.int64)
        corner_vt = _indices(path, self.corner_vt, lines[vt_at], defined[vt_at, 1], len(self.vt.lines),
                             "texture coordinate", "texture coordinates")
        vn_at = np.asarray(self.vn_at, dtype=np.int64)
        corner_vn = _indices(path, self.corner_vn, lines[vn_at], defined[vn_at, 2],
                             len(file_normals), "normal", "normals")
        normals = None
        if len(vn_at) == len(corner_v):  # every corner has a normal (vn_at is then 0..C-1)
            corner_n = _unit(file_normals[corner_vn])
            vertices, corner_v, normals, copies = _split_by_normal(vertices, corner_v, corner_n)
            if colors is not None:
                colors = np.concatenate([colors, colors[copies]])
            if len(vertices) > _MAX_VERTICES:
                _fail(path, None, f"{len(vertices)} vertices once split where normals differ, "
                      "more than int32 face indices can address")
        fan = _fan(arity)
        faces = corner_v[fan]
        texcoords = face_texcoords = None
        if len(vt_at) == len(corner_v):  # every corner has a vt, in corner order
            texcoords, face_texcoords = file_uv, corner_vt[fan]
        return _ObjData(vertices, faces, normals, self._groups(arity), tuple(self.group_names),
                        tuple(self.mtllibs), tuple(self.group_lines), texcoords, face_texcoords, colors)

    def _groups(self, arity: np.ndarray) -> np.ndarray:
        """(F,) the group of each triangle: that of the last usemtl before its face, or -1."""
        latest = np.searchsorted(self.usemtl_lines, self.corners.lines) - 1  # (P,), -1: none yet
        groups = np.asarray(self.usemtl_groups + [-1], dtype=np.int64)  # so [-1] gives -1
        return np.repeat(groups[latest], arity - 2)


def _read_obj(path: str | os.PathLike) -> _ObjData:
    """Everything `load_obj` reads from an OBJ file, with the per-face `usemtl` groups
    (what `check_obj` read of the file as it is now, if it read it: not twice)."""
    path = os.fsdecode(path)
    kept = _checked.pop(_identity(path), None)
    if kept is not None:
        return kept
    reader = _ObjReader(path)
    reader.read(_statements(_read_text(path)))
    return reader.finish()


# OBJ files read by `check_obj` (the command line's check, before JAX loads), each kept
# until `_read_obj` reads it once more: by (path, and the file's identity and mtime).
_checked: dict = {}


def check_obj(path: str | os.PathLike) -> _ObjData:
    """Read an OBJ file as `load_obj` reads it (MeshError the same), keeping what it read
    for the next `_read_obj` of the same unchanged file."""
    path = os.fsdecode(path)
    key = _identity(path)
    if key in _checked:
        return _checked[key]
    reader = _ObjReader(path)
    reader.read(_statements(_read_text(path)))
    data = reader.finish()
    if key is not None and key == _identity(path):
        _checked[key] = data
    return data


def library_paths(path: str | os.PathLike, data: _ObjData) -> tuple:
    """(line, path) of each material library the OBJ at `path` names, resolved against
    its folder."""
    base = os.path.dirname(os.path.abspath(os.fsdecode(path)))
    return tuple((line, os.path.join(base, name)) for line, name in data.mtllibs)
