"""Targets from image files: colour encodings (linear, sRGB, a gamma), PNG 8/16 bit, JPEG and
.npy, EXIF orientation, and the noise a file's quantisation implies. The checks a
photograph needs after a fit are `fitting._tone`."""

from __future__ import annotations

import dataclasses
import math
import os
import struct

import numpy as np

from ._checks import FitError
from ._encoding import GAMMA_RANGE as GAMMA_RANGE
from ._encoding import LINEAR as LINEAR
from ._encoding import SRGB as SRGB
from ._encoding import Encoding as Encoding
from ._encoding import parse_encoding as parse_encoding
from ._image_kind import FORMATS as FORMATS
from ._image_kind import file_kind as file_kind
from ._pixels import check_target  # (NumPy only: no JAX)

# -- reading files -----------------------------------------------------------------------

@dataclasses.dataclass
class TargetImage:
    """A target read from a file (`read_target`): linear values, and how they were read.

    Fields:
        image: (H, W, 3|4) float64 linear colours in [0, 1] (alpha, if any, as stored).
        encoding: the `Encoding` the colour channels were decoded with.
        why: where that encoding came from, for a person ("the PNG's sRGB chunk", ...).
        noise_map: (H, W, 3) float64, per pixel and channel the standard deviation the
            file's quantisation leaves in linear units: half a step of its bit depth after
            decoding (for JPEG, with its blocks' quantisation added); see `noise_of`.
        path, format ("png", "jpeg", "npy"), bits (bits a sample; None for .npy),
        orientation: the EXIF orientation applied (1: none); quantum: half a step of the
            file's values in encoded units (0.5 / 255 for 8 bits; for JPEG with its DCT
            rounding added as a standard deviation), what `noise_map` is made of.

    `np.asarray(t)` is `t.image`; `fitting.fit` takes a `TargetImage` as a target and
    then defaults its noise to the file's (`noise_map` over the fitted pixels).
    """

    image: np.ndarray
    encoding: Encoding
    why: str
    noise_map: np.ndarray
    path: str = ""
    format: str = ""
    bits: int | None = None
    orientation: int = 1
    quantum: float = 0.5 / 255

    def __array__(self, dtype=None, copy=None):
        return self.image if dtype is None else self.image.astype(dtype)

    @property
    def shape(self):
        return self.image.shape

    def record(self, noise: float | None = None) -> dict:
        """What RESULT.json says about how this target was read."""
        out = {"path": os.path.abspath(self.path) if self.path else None, "format": self.format,
               "bits": self.bits, "encoding": str(self.encoding), "why": self.why,
               "orientation": self.orientation}
        if noise is not None:
            out["noise"] = noise
        return out


def png_colour_chunks(path: str) -> dict:
    """The PNG's colour chunks before its image data: {"sRGB": intent, "gAMA": file gamma
    (the encoding exponent, 0.45455 for 1/2.2), "iCCP": profile name}, those present."""
    found = {}
    with open(path, "rb") as fh:
        fh.read(8)
        while True:
            head = fh.read(8)
            if len(head) < 8:
                break
            length, kind = struct.unpack(">I4s", head)
            if kind in (b"IDAT", b"IEND"):
                break
            data = fh.read(length) if kind in (b"sRGB", b"gAMA", b"iCCP") else fh.seek(length, 1) and b""
            fh.read(4)  # CRC (pypng checks it when the image is read)
            if kind == b"sRGB" and len(data) == 1:
                found["sRGB"] = data[0]
            elif kind == b"gAMA" and len(data) == 4:
                found["gAMA"] = struct.unpack(">I", data)[0] / 100000
            elif kind == b"iCCP":
                found["iCCP"] = data.split(b"\0", 1)[0].decode("latin-1", "replace")
    return found


def _png_encoding(path: str) -> tuple[Encoding, str]:
    """The encoding a PNG's chunks state, PNG's rule of precedence (sRGB, iCCP, gAMA)."""
    chunks = png_colour_chunks(path)
    if "sRGB" in chunks:
        return SRGB, "the PNG's sRGB chunk"
    if "iCCP" in chunks:
        return SRGB, (f"the PNG's ICC profile ({chunks['iCCP'] or 'unnamed'}), read with the sRGB curve "
                      "(a profile's own curve is not applied)")
    if "gAMA" in chunks and chunks["gAMA"] > 0:
        g = 1 / chunks["gAMA"]
        if abs(g - 1) < 1e-3:
            return LINEAR, "the PNG's gAMA chunk (gamma 1: linear)"
        if not GAMMA_RANGE[0] <= g <= GAMMA_RANGE[1]:
            raise FitError(f"{path}: the PNG's gAMA chunk states gamma {g:.4g}; expected "
                           f"{GAMMA_RANGE[0]:g} to {GAMMA_RANGE[1]:g} (pass an encoding)")
        return Encoding("gamma", round(g, 4)), f"the PNG's gAMA chunk (file gamma {chunks['gAMA']:.5g})"
    return LINEAR, "a PNG without colour chunks (sRGB, gAMA, iCCP): linear, as jaxphong render writes"


def _read_png(path: str) -> tuple[np.ndarray, bool, int]:
    """(samples scaled to [0, 1] as float64 (H, W, C), whether greyscale, bits a sample).

    16-bit files are decoded by pypng: Pillow cuts them to 8 bits (by truncation, so
    biased low). Palette files come out as RGB(A), their palette's depth 8 bits. An
    8-bit file without a palette or tRNS chunk, whole (`_png_problem`), is decoded by
    Pillow: the same samples, some 50x faster than pypng's pure Python."""
    with open(path, "rb") as fh:
        data = fh.read()
    planes = _plain_8_bit_png(data)
    if planes:
        import io

        from PIL import Image

        from ._image_kind import _png_problem

        if _png_problem(data) is None:
            with Image.open(io.BytesIO(data)) as im:
                samples = np.asarray(im)
            height, width = samples.shape[:2]
            return samples.reshape(height, width, planes).astype(np.float64) / 255, planes in (1, 2), 8
    import png

    reader = png.Reader(bytes=data)
    width, height, rows, info = reader.asDirect()  # palettes expanded; tRNS made alpha
    planes, depth = info["planes"], info["bitdepth"]
    data = np.vstack([np.asarray(row, np.uint32) for row in rows]) if height else np.zeros((0, 0))
    image = data.reshape(height, width, planes).astype(np.float64) / (2 ** depth - 1)
    return image, bool(info["greyscale"]), int(depth)


def _plain_8_bit_png(data: bytes) -> int:
    """The samples a pixel (1, 2, 3, 4) of an 8-bit greyscale or RGB PNG, with or without
    alpha, and without a tRNS chunk (no palette, no transparent colour); else 0."""
    if len(data) < 33 or data[12:16] != b"IHDR" or data[24] != 8 or data[25] not in (0, 2, 4, 6):
        return 0
    at = 8
    while at + 8 <= len(data):  # (a tRNS chunk comes before the image data)
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        if kind == b"tRNS":
            return 0
        if kind == b"IDAT":
            return {0: 1, 4: 2, 2: 3, 6: 4}[data[25]]
        at += 12 + length
    return 0


def _read_jpeg(path: str) -> tuple[np.ndarray, str, float]:
    """(8-bit samples scaled to [0, 1] as float64 (H, W, 3), Pillow's mode as stored, the
    standard deviation the file's DCT quantisation leaves in 8-bit codes)."""
    from PIL import Image

    with Image.open(path) as im:
        mode = im.mode
        tables = getattr(im, "quantization", None) or {}
        image = None if mode in ("L", "CMYK", "I;16") else np.asarray(im.convert("RGB"), np.float64) / 255
    return image, mode, jpeg_code_noise(tables)


def jpeg_code_noise(tables: dict) -> float:
    """The RMS colour error, in 8-bit codes, that a JPEG's DCT quantisation leaves.

    Each coefficient is rounded to a multiple of its table entry q: an error uniform over
    q (standard deviation q / sqrt(12)) for a coefficient much larger than q, the whole
    coefficient (less) for a smaller one. The DCT is orthonormal, so the error's
    variance a pixel is the mean over the 64 coefficients; with half of that (most of a
    smooth image's high frequencies are zero and cost less) as the estimate. Chroma
    errors reach R, G and B through the YCbCr matrix (1.91 of a chroma variance on the
    average channel)."""
    if not tables:
        return 0.0
    luma = float(np.mean(np.square(np.asarray(tables.get(0, [0]), np.float64)))) / 12
    chroma = float(np.mean(np.square(np.asarray(tables.get(1, tables.get(0, [0])), np.float64)))) / 12
    return math.sqrt(0.5 * (luma + 1.911 * chroma))


def exif_orientation(path: str) -> int:
    """The EXIF orientation tag (1 to 8) of a JPEG or PNG (eXIf chunk); 1 without one."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            value = int(im.getexif().get(0x0112, 1))
    except Exception:  # an unreadable EXIF block: the image itself is read, upright
        return 1
    return value if 1 <= value <= 8 else 1


def orient(image: np.ndarray, orientation: int) -> np.ndarray:
    """(H, W, ...) as stored -> as it is to be seen, by the EXIF orientation 1 to 8 (what
    `PIL.ImageOps.exif_transpose` does, for arrays of any depth)."""
    ops = {1: lambda a: a, 2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
           5: lambda a: np.swapaxes(a, 0, 1), 6: lambda a: np.rot90(a, -1),
           7: lambda a: np.rot90(a, 2).swapaxes(0, 1), 8: lambda a: np.rot90(a, 1)}
    return np.ascontiguousarray(ops[orientation](image))


def _read_raw(path: str, what: str):
    """(kind, array, greyscale or None, bits or None, JPEG code noise) of the file."""
    kind = file_kind(path)
    try:
        if kind == "npy":
            return kind, np.load(path, allow_pickle=False), None, None, 0.0
        if kind == "png":
            image, grey, bits = _read_png(path)
            return kind, image, grey, bits, 0.0
        image, mode, code_noise = _read_jpeg(path)
        if image is None:
            what_mode = {"L": "a greyscale JPEG", "CMYK": "a CMYK JPEG"}.get(mode, f"a {mode} JPEG")
            raise FitError(f"{path}: {what_mode}; a target needs colour (RGB). Convert it to RGB")
        return kind, image, False, 8, code_noise
    except FitError:
        raise
    except MemoryError:
        raise FitError(f"{path}: too large to read") from None
    except Exception as e:  # pypng / Pillow / numpy raise many kinds on a damaged file
        text = " ".join(str(e).split()) or type(e).__name__
        raise FitError(f"{path}: cannot read {what}, damaged {kind} file? ({type(e).__name__}: {text})") from None


def read_target(path, encoding="auto") -> TargetImage:
    """Read a target image file and decode it to linear values.

    Args:
        path: a PNG (RGB or RGBA or palette, 8 or 16 bits a sample), a JPEG (RGB, 8
            bits), or a NumPy .npy float array (H, W, 3|4) of values in [0, 1]; which of
            them is read from the file's first bytes. A JPEG's or PNG's EXIF orientation
            is applied (the array is as the picture is seen).
        encoding: "linear", "srgb", a gamma (2.2 or "2.2": linear = value ** 2.2), or
            "auto": a PNG's sRGB or iCCP chunk means sRGB and its gAMA chunk the gamma it
            states; any JPEG is sRGB; a PNG without such a chunk, and a .npy file, are
            linear (as `jaxphong render` writes them). Alpha is never decoded.

    Returns:
        `TargetImage`: the linear image and how it was read (`encoding`, `why`), with the
        noise its quantisation implies (`noise_map`).

    Raises:
        FitError: one line naming the file: missing, unreadable, damaged, of another
            format, greyscale (a colour target is needed), not float (.npy), of the wrong
            shape, with values that are not finite or outside [0, 1]; or the encoding is
            not one of those above.
    """
    path = os.fspath(path)
    given = parse_encoding(encoding)
    kind, image, grey, bits, code_noise = _read_raw(path, "image")
    if grey:
        raise FitError(f"{path}: a greyscale PNG; a target needs colour (RGB or RGBA). "
                       "Convert it to RGB if the object really is grey")
    image = check_target(image, name=path)
    orientation = 1 if kind == "npy" else exif_orientation(path)
    image = orient(image, orientation)
    if given != "auto":
        enc, why = given, "given"
    elif kind == "jpeg":
        enc, why = SRGB, "a JPEG: sRGB, as cameras write them"
    elif kind == "png":
        enc, why = _png_encoding(path)
    else:
        enc, why = LINEAR, "a .npy array: linear, as jaxphong render writes"
    if kind == "npy":
        # Float values: the quantisation is the float's own, half a step at 1.
        quantum = 0.5 * float(np.finfo(np.load(path, mmap_mode="r").dtype).eps)
    else:
        # Half a code step, with JPEG's DCT rounding added (in codes, as a standard deviation).
        quantum = (math.hypot(0.5, code_noise) if kind == "jpeg" else 0.5) / (2 ** bits - 1)
    noise_map = _noise_map(enc, image[..., :3], quantum)
    linear = image.copy()
    linear[..., :3] = enc.decode(image[..., :3])
    return TargetImage(linear, enc, why, noise_map, path=path, format=kind, bits=bits, orientation=orientation,
                       quantum=quantum)


def _noise_map(enc: Encoding, encoded: np.ndarray, half: float) -> np.ndarray:
    """Per value, half the span of linear values `half` either side of the encoded value
    reaches: the quantisation's linear noise (the secant, finite at sRGB's toe and at a
    gamma curve's zero slope)."""
    lo, hi = np.clip(encoded - half, 0, 1), np.clip(encoded + half, 0, 1)
    return (enc.decode(hi) - enc.decode(lo)) / np.maximum(hi - lo, 1e-300) * half


def decode_array(image, encoding) -> tuple[np.ndarray, Encoding]:
    """A float array of encoded values (H, W, 3|4) in [0, 1] -> linear (alpha as it is)."""
    enc = parse_encoding(encoding)
    image = check_target(image)
    if enc == "auto":
        return image, LINEAR
    out = image.copy()
    out[..., :3] = enc.decode(image[..., :3])
    return out, enc


def is_file(target) -> bool:
    return isinstance(target, (str, os.PathLike))


# -- a fit of targets read from files --------------------------------------------------------

@dataclasses.dataclass
class Prepared:
    """Targets as `fit` takes them (linear arrays), the noise they imply, and how each was read."""

    targets: list
    noise: float | None
    sources: list          # per target: a TargetImage, or None for an array
    encodings: list        # per target: the Encoding its values are in (linear for arrays)
    masks: list | None     # the masks to fit with: the given ones, JPEG's silhouette band left out
    notes: list = dataclasses.field(default_factory=list)  # per target: what was left out, or ""
    scenes: list = dataclasses.field(default_factory=list)  # the scenes, as a list (one a target)
    stated: bool = False   # whether `noise` was given (else it is the files' own)


def prepare(scenes, targets, encoding, masks, noise) -> Prepared | None:
    """`fit`'s targets read (paths), decoded (arrays with an encoding given) and their
    default noise found; None when there is nothing to do (linear arrays, "auto")."""
    import jaxphong as jp

    single = isinstance(scenes, jp.Scene)
    listed = [targets] if single or is_file(targets) or isinstance(targets, TargetImage) else list(targets)
    enc = parse_encoding(encoding)
    if enc == "auto" and not any(is_file(t) or isinstance(t, TargetImage) for t in listed):
        return None
    arrays, sources, encodings = [], [], []
    for t in listed:
        if is_file(t):
            t = read_target(t, enc)
        if isinstance(t, TargetImage):
            if enc != "auto" and t.encoding != enc:
                raise FitError(f"encoding: {t.path or 'a target'} was read as {t.encoding} ({t.why}); "
                               f"read it again with encoding {enc}, or pass its path")
            arrays.append(t.image)
            sources.append(t)
            encodings.append(t.encoding)
        else:
            image, e = decode_array(t, enc)
            arrays.append(image)
            sources.append(None)
            encodings.append(e)
    stated = noise is not None
    scene_list = [scenes] if single else list(scenes)
    mask_list = None if masks is None else ([masks] if single else list(masks))
    mask_list, notes = _jpeg_masks(scene_list, sources, mask_list)
    if noise is None and any(s is not None for s in sources):
        noise = fitted_noise(scene_list, sources, mask_list)
    return Prepared(arrays, noise, sources, encodings, mask_list, notes, scene_list, stated)


# JPEG subsamples colour (2x2 pixels) and rings at sharp edges within its 8x8 blocks: along
# an object's silhouette its colours mix with the background's (measured: a 64x64 render at
# quality 95, channel means off by 1 code of 255 at the edge, unbiased 3 pixels in).
JPEG_BAND = 3


def _jpeg_masks(scenes, sources, masks):
    """(The masks with a JPEG target's pixels within JPEG_BAND of its render's silhouette
    left out, where that leaves at least half of them (None where nothing changes); per
    target a note saying so, or "")."""
    from ._target import _visibility

    notes = [""] * len(sources)
    if not any(s is not None and s.format == "jpeg" for s in sources):
        return masks, notes
    out = list(masks) if masks is not None else [None] * len(sources)
    for i, (scene, source) in enumerate(zip(scenes, sources)):
        if source is None or source.format != "jpeg" or source.image.shape[:2] != (scene.height, scene.width):
            continue
        covered = np.asarray(_visibility(scene)[2], bool)
        inner = covered.copy()
        for _ in range(JPEG_BAND):  # erosion by the 4-neighbourhood, the image's edge counting as outside
            p = np.pad(inner, 1, constant_values=False)
            inner = p[1:-1, 1:-1] & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
        given = out[i]
        keep = inner if given is None or np.shape(given) != inner.shape else inner & (np.asarray(given) > 0)
        whole = covered if given is None or np.shape(given) != covered.shape else covered & (np.asarray(given) > 0)
        if keep.sum() >= 0.5 * whole.sum():
            out[i] = keep
            notes[i] = f"; pixels within {JPEG_BAND} of the silhouette left out (JPEG's colour bleeds there)"
    return out, notes


def fitted_noise(scenes, sources, masks) -> float | None:
    """The RMS of the targets' `noise_map` over the pixels a fit uses (the mesh covers
    them, the target's alpha and the mask keep them); None without a file's target."""
    from ._target import _visibility

    masks = list(masks) if masks is not None else [None] * len(sources)
    total, count = 0.0, 0
    for scene, source, mask in zip(scenes, sources, masks):
        if source is None or source.image.shape[:2] != (scene.height, scene.width):
            continue  # an array target, or one `fit` will refuse for its size
        keep = np.asarray(_visibility(scene)[2], bool)
        if source.image.shape[2] == 4:
            keep = keep & (source.image[..., 3] > 0)
        if mask is not None and np.shape(mask) == keep.shape:
            keep = keep & (np.asarray(mask) > 0)
        values = source.noise_map[keep]
        total += float(np.sum(values ** 2))
        count += values.size
    return math.sqrt(total / count) if count else None


def finish(result, prepared: Prepared, weights=None, pending: list | None = None):
    """The result of a fit of `prepared` targets, with how each was read and the encoding
    check (`encoding_check`) in place of the power-law one; `pending`: the power-law
    checks the fit left undone (`fitting._tone.power_law_deferred`), made where the
    encoding check is not."""
    result.sources = [dict(s.record(), why=s.why + note) if s is not None else {"path": None, "format": "array", "bits": None,
                                                        "encoding": str(e), "why": "an array" if e == LINEAR
                                                        else "given"}
                      for s, e, note in zip(prepared.sources, prepared.encodings,
                                            prepared.notes or [""] * len(prepared.sources))]
    from ._tone import settle

    if not result.scenes or result.setup_error is not None or not result.free or result.maps:
        # (A fit of texture maps or vertex colours: the encoding check refits scalar
        # values by their dense Jacobian, which such a fit never forms.)
        settle(result, pending)
        return result
    targets, masks = prepared.targets, prepared.masks
    weights = weights if isinstance(weights, (list, tuple)) or weights is None else [weights]
    # The gains are named one a target ("exposure[1]"); `fit` makes them from "exposure".
    free = [n for n in result.free if not n.startswith("exposure[")]
    free += ["exposure"] if len(free) < len(result.free) else []
    from ._interrupts import keep
    from ._tone import TONE_PREFIX, encoding_check

    try:
        check = encoding_check(result.scenes, targets, free, masks, weights, prepared, result.noise)
    except KeyboardInterrupt as e:  # (it refits, and may compile for a second or more)
        keep(e)
        settle(result, pending)
        result.status = "interrupted"
        result.message = (f"interrupted in the encoding check after {result.steps} steps: the values are the "
                          "solve's, the check not made")
        return result
    if check is None:
        settle(result, pending)
    else:  # in place of the power law's finding
        result.warnings = [w for w in result.warnings if not w.startswith(TONE_PREFIX)]
        result.tone_curve = check
        if check["flagged"]:
            result.warnings.append(check["warning"])
    return result
