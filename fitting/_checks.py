"""What every fitting entry point checks of its arguments before anything is compiled,
the error it raises, and the noise level below which image differences mean nothing."""

from __future__ import annotations

import math
import numbers  # (not NumPy: the command line checks with these before it loads anything heavy)

# The noise level below which image differences are taken as meaningless when deciding
# identifiability: half an 8-bit step. A noise-free synthetic target still has this.
NOISE_FLOOR = 0.5 / 255


class FitError(ValueError):
    """Inputs to a fit that cannot work: a target of the wrong size, an empty mask, ..."""


def check_noise(noise) -> float | None:
    """The stated noise level: None, or a positive finite number (else FitError)."""
    if noise is None:
        return None
    try:
        value = float(noise)
    except (TypeError, ValueError):
        raise FitError(f"noise: expected a number, got {noise!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise FitError(f"noise: must be a positive finite number (a standard deviation in linear units), "
                       f"got {noise!r}")
    return value


def check_max_steps(max_steps) -> int | None:
    """The solver step limit as an int >= 1, or None for the default (`step_limit`); else
    FitError: the one rule of `fit`, its relatives and the command line's --max-steps."""
    if max_steps is None:
        return None
    if isinstance(max_steps, bool) or not isinstance(max_steps, numbers.Integral) or max_steps < 1:
        raise FitError(f"max_steps: expected a whole number >= 1, got {max_steps!r}")
    return int(max_steps)


def check_starts(starts) -> int:
    """The number of starting points as an int >= 1 (else FitError)."""
    if isinstance(starts, bool) or not isinstance(starts, numbers.Integral) or starts < 1:
        raise FitError(f"starts: expected a whole number >= 1, got {starts!r}")
    return int(starts)
