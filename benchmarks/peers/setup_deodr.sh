#!/usr/bin/env bash
# Create the DEODR peer's own virtual environment: .peers/deodr (gitignored).
#
#     bash benchmarks/peers/setup_deodr.sh
#
# DEODR (https://github.com/martinResearch/DEODR) ships a manylinux wheel with its C++ core
# compiled in, so nothing is built here. Its wheel does not declare two imports it needs:
# typing_extensions (deodr/differentiable_renderer.py) and trimesh (deodr/triangulated_mesh.py
# evaluates the `Trimesh` annotation at import, so `import deodr` fails with a NameError without
# it), so both are installed explicitly. Every version is
# pinned so that the figures are reproducible. Idempotent: it does nothing when the venv
# already holds these versions. On a bare Debian/Ubuntu machine it apt-installs python3-venv
# (as root) when `python3 -m venv` cannot create a venv with pip.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="$ROOT/.peers/deodr"
PY="${PYTHON:-python3}"
PINS=(deodr==0.2.3 numpy==2.4.6 scipy==1.17.1 typing_extensions==4.16.0 trimesh==5.2.5)

installed_ok() {
    [ -x "$VENV/bin/python" ] && "$VENV/bin/python" - "${PINS[@]}" <<'EOF'
import sys
from importlib.metadata import version, PackageNotFoundError
for pin in sys.argv[1:]:
    name, want = pin.split("==")
    try:
        if version(name) != want:
            sys.exit(1)
    except PackageNotFoundError:
        sys.exit(1)
import deodr.differentiable_renderer_cython  # the compiled core loads
EOF
}

if installed_ok; then
    echo "setup_deodr: $VENV already has ${PINS[*]}; nothing to do"
    exit 0
fi

# DEODR's wheels are CPython 3.9+ manylinux; the venv needs ensurepip (Debian: python3-venv).
if ! "$PY" -c 'import ensurepip, venv' 2>/dev/null; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "setup_deodr: $PY lacks venv/ensurepip; run as root or: apt-get install python3-venv" >&2
        exit 1
    fi
    echo "setup_deodr: installing python3-venv with apt-get"
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup_deodr: creating venv $VENV with $("$PY" --version 2>&1)"
    mkdir -p "$(dirname "$VENV")"
    "$PY" -m venv "$VENV"
fi

echo "setup_deodr: pip-installing ${PINS[*]}"
"$VENV/bin/python" -m pip install -q "${PINS[@]}" 2>&1 | grep -v "^WARNING: Location" || true
# pip's status is checked by installed_ok below (the grep above only hides the mirror's noise).

installed_ok || { echo "setup_deodr: install finished but the check failed" >&2; exit 1; }
echo "setup_deodr: done: $("$VENV/bin/python" -m pip freeze | tr '\n' ' ')"
