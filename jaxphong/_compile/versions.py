"""Installed versions of the packages a result or a kept program depends on."""

from __future__ import annotations

import importlib.metadata


def package_versions(names) -> dict:
    """name -> installed version, or None for a package that is not installed."""
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out
