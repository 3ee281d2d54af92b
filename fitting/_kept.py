"""fitting's programs kept on disk between processes: `jp.kept_call`, keyed also by the
versions of the solver libraries the programs are traced with, so that upgrading one of
them traces them afresh."""

from __future__ import annotations

import functools

import jaxphong as jp


@functools.cache
def solver_versions() -> tuple:
    """((name, version), ...) of optimistix, lineax and optax (None where not installed)."""
    return tuple(sorted(jp.package_versions(("optimistix", "lineax", "optax")).items()))


def kept_call(name: str, fun, *args):
    """`jp.kept_call(name, fun, *args)` keyed by `solver_versions()` too."""
    return jp.kept_call(name, fun, *args, key=solver_versions())
