"""The exit status of a fit's result (`jaxphong fit`, and each line of `fit-many`); the
statuses themselves are the command's one table, `jaxphong.exit_codes`. Imports nothing
that takes time."""

from __future__ import annotations

from jaxphong.exit_codes import (
    EXIT_FLAGGED,
    EXIT_INTERRUPTED,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
)


def exit_code(result) -> int:
    """The exit code for a fit's result: 0 only for a result to trust (`result.ok`)."""
    if result.status == "interrupted":
        return EXIT_INTERRUPTED
    if not result.converged:
        return EXIT_NOT_CONVERGED
    return EXIT_OK if result.ok else EXIT_FLAGGED
