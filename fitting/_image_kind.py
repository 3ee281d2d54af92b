"""What kind of image a file holds, from its first bytes, and whether its header is one
that `fitting.read_target` can decode (`check_image_file`), in a module that imports
neither JAX nor NumPy: the command line refuses a damaged or foreign target before JAX is
loaded. The decoding itself is `fitting._photo`."""

from __future__ import annotations

import os
import struct
import zlib

from ._checks import FitError

_PNG = b"\x89PNG\r\n\x1a\n"
_NPY = b"\x93NUMPY"
_JPEG = b"\xff\xd8\xff"
# Other formats a user may hand us by mistake, by their first bytes, for the message.
_OTHER_FORMATS = ((b"GIF8", "GIF"), (b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"), (b"BM", "BMP"),
                  (b"RIFF", "WebP"), (b"\x00\x00\x00\x0cjP", "JPEG 2000"))
FORMATS = "PNG (8 or 16 bit), JPEG or NumPy .npy"


def file_kind(path: str) -> str:
    """"png", "jpeg" or "npy", from the file's first bytes (not its name); else a FitError."""
    if os.path.isdir(path):
        raise FitError(f"{path}: is a directory, not an image file")
    if not os.path.lexists(path):
        raise FitError(f"{path}: file not found")
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
    except OSError as e:
        raise FitError(f"{path}: cannot open ({e.strerror or e})") from None
    if head.startswith(_PNG):
        return "png"
    if head.startswith(_NPY):
        return "npy"
    if head.startswith(_JPEG):
        return "jpeg"
    kind = next((name for magic, name in _OTHER_FORMATS if head.startswith(magic)), None)
    what = f"a {kind} file" if kind else ("an empty file" if not head else f"not a {FORMATS} file")
    raise FitError(f"{path}: {what}; images are read from {FORMATS} files")


# A PNG's bit depths for each colour type (the PNG specification, table 11.1).
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_PNG_PLANES = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
# The JPEG processes Pillow decodes: baseline, extended and progressive Huffman (SOF0-2).
_JPEG_FRAMES = {0xC0, 0xC1, 0xC2}
_JPEG_OTHER_FRAMES = {0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def check_image_file(path: str, what: str = "image") -> str:
    """The file's kind (`file_kind`) once its structure is one the readers decode: a PNG's
    chunks whole, its header valid and its image data the size the header implies; a
    JPEG's markers up to a frame header of a process Pillow decodes; a .npy file's header.
    Reads the file, decodes no pixels into arrays (that is `fitting.read_target`'s work);
    FitError naming the file, as the readers' own would."""
    kind = file_kind(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise FitError(f"{path}: cannot open ({e.strerror or e})") from None
    problem = {"png": _png_problem, "jpeg": _jpeg_problem, "npy": _npy_problem}[kind](data)
    if problem:
        raise FitError(f"{path}: cannot read {what}, damaged {kind} file? ({problem})")
    return kind


def _png_problem(data: bytes) -> str | None:
    """What is wrong with a PNG's structure, or None."""
    at, header, idat = 8, None, []
    while True:
        if at + 8 > len(data):
            if idat:  # (no IEND after whole image data: the readers read it)
                break
            return "the file ends before its image data"
        length, kind = struct.unpack(">I4s", data[at:at + 8])
        body = data[at + 8:at + 8 + length]
        crc = data[at + 8 + length:at + 12 + length]
        if len(body) < length or len(crc) < 4:
            return f"the file ends inside its {kind.decode('latin-1')!r} chunk"
        if struct.unpack(">I", crc)[0] != zlib.crc32(kind + body):
            return f"the {kind.decode('latin-1')!r} chunk's checksum is wrong"
        if header is None and kind != b"IHDR":
            return "the first chunk is not IHDR"
        if kind == b"IHDR":
            if length != 13:
                return "an IHDR chunk of the wrong length"
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        at += 12 + length
    width, height, depth, colour, compression, filtering, interlace = header
    if width == 0 or height == 0:
        return f"an image of {width}x{height} pixels"
    if depth not in _PNG_DEPTHS.get(colour, ()):
        return f"bit depth {depth} with colour type {colour} is not a PNG's"
    if compression or filtering or interlace not in (0, 1):
        return "an unknown compression, filter or interlace method"
    if not idat:
        return "no image data (IDAT)"
    try:
        pixels = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        return f"its image data cannot be inflated ({e})"
    bits = depth * _PNG_PLANES[colour]
    row = lambda w: 0 if w == 0 else 1 + (w * bits + 7) // 8
    if interlace:  # Adam7: seven passes, each its own rows of its own width
        passes = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
        size = sum(row((width - x + dx - 1) // dx) * ((height - y + dy - 1) // dy) for x, y, dx, dy in passes
                   if width > x and height > y)
    else:
        size = row(width) * height
    if len(pixels) < size:
        return f"its image data holds {len(pixels)} bytes of the {size} its header implies"
    return None


def _jpeg_problem(data: bytes) -> str | None:
    """What is wrong with a JPEG's markers before its frame header, or None."""
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return f"no marker at byte {at}"
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        length = struct.unpack(">H", data[at + 2:at + 4])[0]
        if marker in _JPEG_FRAMES:
            frame = data[at + 4:at + 2 + length]
            if length < 8 or len(frame) < 6:
                return "the file ends inside its frame header"
            precision, _, width, _ = struct.unpack(">BHHB", frame[:6])  # (a height of 0 is set later, by DNL)
            if precision != 8:
                return f"{precision}-bit samples (8-bit JPEG is read)"
            if width == 0:
                return "an image of width 0"
            if at + 2 + length >= len(data):
                return "the file ends after its frame header"
            return None
        if marker in _JPEG_OTHER_FRAMES:
            return f"a JPEG process (marker 0xFF{marker:02X}) that is not read (baseline or progressive is)"
        if marker in (0xD9, 0xDA) or length < 2:
            return "no frame header before the image data"
        at += 2 + length
    return "the file ends before its frame header"


def _npy_problem(data: bytes) -> str | None:
    """What is wrong with a .npy file's header, or None."""
    import ast

    if len(data) < 10:
        return "the file ends inside its header"
    major = data[6]
    size, start = (struct.unpack("<H", data[8:10])[0], 10) if major == 1 else (
        (struct.unpack("<I", data[8:12])[0], 12) if len(data) >= 12 else (None, 0))
    if major not in (1, 2, 3) or size is None or start + size > len(data):
        return "a header that is not NumPy's"
    try:
        header = ast.literal_eval(data[start:start + size].decode("latin-1"))
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return "a header that is not NumPy's"
    if not isinstance(header, dict) or not {"descr", "fortran_order", "shape"} <= set(header):
        return "a header that is not NumPy's"
    if not isinstance(header["shape"], tuple) or not all(isinstance(n, int) and n >= 0 for n in header["shape"]):
        return "a header that is not NumPy's"
    return None
