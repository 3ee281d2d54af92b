"""Colour encodings of target files (linear, sRGB, a gamma) and their spelling
(`parse_encoding`), in a module that loads neither JAX nor NumPy until a value is decoded:
the command line refuses a bad --encoding before JAX is loaded."""

from __future__ import annotations

import dataclasses
import math
import numbers

from ._checks import FitError

TYPE_CHECKING = False  # (typing's, without importing typing)
if TYPE_CHECKING:
    import numpy as np


@dataclasses.dataclass(frozen=True)
class Encoding:
    """How a file's values map to linear light: "linear", "srgb" (IEC 61966-2-1) or
    "gamma" (linear = value ** gamma). `str()` is the name `parse_encoding` reads back."""

    name: str
    gamma: float | None = None

    def __str__(self) -> str:
        return f"{self.gamma:g}" if self.name == "gamma" else self.name

    def decode(self, v: np.ndarray) -> np.ndarray:
        """Encoded values in [0, 1] -> linear values in [0, 1] (float64)."""
        import numpy as np

        v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
        if self.name == "srgb":
            return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
        if self.name == "gamma":
            return v ** self.gamma
        return v

    def encode(self, x: np.ndarray) -> np.ndarray:
        """Linear values in [0, 1] -> encoded values in [0, 1] (float64): `decode`'s inverse."""
        import numpy as np

        x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
        if self.name == "srgb":
            return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
        if self.name == "gamma":
            return x ** (1 / self.gamma)
        return x


LINEAR, SRGB = Encoding("linear"), Encoding("srgb")
# Gammas accepted: wider than any real display or camera curve (1.0 to 2.8), narrow enough
# that decoding an 8-bit file does not collapse it to a few levels.
GAMMA_RANGE = (0.2, 5.0)


def parse_encoding(value, where: str = "encoding"):
    """"auto", or an `Encoding`, from "auto", "linear", "srgb", a gamma ("2.2", 2.2) or an
    `Encoding`; else a FitError naming `where` and the value."""
    if isinstance(value, Encoding):
        return value
    expected = "auto, linear, srgb or a gamma (a positive number such as 2.2)"
    if isinstance(value, bool) or value is None:
        raise FitError(f"{where}: expected {expected}, got {value!r}")
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("auto", "linear", "srgb"):
            return "auto" if text == "auto" else Encoding(text)
        if text.startswith("gamma"):
            text = text[5:].strip(" =")
        try:
            gamma = float(text)
        except ValueError:
            raise FitError(f"{where}: expected {expected}, got {value[:40]!r}") from None
    elif isinstance(value, numbers.Real):
        gamma = float(value)
    else:
        raise FitError(f"{where}: expected {expected}, got {type(value).__name__}")
    if not math.isfinite(gamma) or gamma <= 0:
        raise FitError(f"{where}: a gamma must be a positive finite number, got {value!r}")
    if not GAMMA_RANGE[0] <= gamma <= GAMMA_RANGE[1]:
        raise FitError(f"{where}: a gamma from {GAMMA_RANGE[0]:g} to {GAMMA_RANGE[1]:g} is expected "
                       f"(2.2 is usual), got {value!r}")
    return LINEAR if gamma == 1.0 else Encoding("gamma", gamma)
