#!/usr/bin/env bash
# Create the jaxrenderer peer's own virtual environment: .peers/jaxrenderer
#
#   bash benchmarks/peers/setup_jaxrenderer.sh
#   .peers/jaxrenderer/bin/python benchmarks/peers/jaxrenderer_peer.py render SCENE.npz --out OUT.json
#
# jaxrenderer 0.3.2 (PyPI `jaxrenderer`, import name `renderer`) calls
# jax.config.update("jax_array", True) at import; JAX 0.4.14 removed that option
# (jaxrenderer issue 18), and the package itself requires jax/jaxlib <0.5. So no shim:
# we pin JAX 0.4.13, the last release that still knows "jax_array", whose jaxlib has
# a CPython 3.11 wheel. Every other package is pinned to a release contemporary with
# it (numpy 1.x, because jaxlib 0.4.13 is built against the NumPy 1 ABI; jaxtyping
# 0.2.23, the last before the noisy "double-decorator" warning that jaxrenderer's
# @jaxtyped @jit stacks trigger on every import).
#
# Idempotent: an existing venv is reused, pip leaves satisfied pins alone, and the
# final import check runs every time.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="$ROOT/.peers/jaxrenderer"

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi

# The complete dependency closure, pinned (pip check below verifies it is consistent).
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
    "jaxrenderer==0.3.2" \
    "jax==0.4.13" \
    "jaxlib==0.4.13" \
    "numpy==1.26.4" \
    "scipy==1.11.4" \
    "ml_dtypes==0.2.0" \
    "opt_einsum==3.3.0" \
    "jaxtyping==0.2.23" \
    "typeguard==2.13.3" \
    "typing_extensions==4.12.2" \
    "importlib-metadata==6.11.0" \
    "zipp==3.20.2"

"$VENV/bin/python" -m pip check --disable-pip-version-check
# The import that fails with current JAX; also prints what was installed.
"$VENV/bin/python" -c '
import importlib.metadata as md
import jax, renderer  # noqa: F401  (renderer = jaxrenderer)
print("jaxrenderer", md.version("jaxrenderer"), "jax", jax.__version__, "jaxlib", md.version("jaxlib"),
      "numpy", md.version("numpy"), "jaxtyping", md.version("jaxtyping"))
'
