#!/usr/bin/env bash
# Build the Mitsuba 3 peer's own environment: .peers/mitsuba.
#
#   bash benchmarks/peers/setup_mitsuba.sh
#
# Idempotent: re-running it only does what is missing. It
#   1. installs Debian's libllvm19 (as root, `apt-get update` first if apt does not know
#      the package): Dr.Jit's LLVM backend aborts with "Cannot select ... fminimum" on the
#      LLVM 15 that Debian 12 ships by default; mitsuba_peer.py points Dr.Jit at LLVM 19
#      through DRJIT_LIBLLVM_PATH;
#   2. creates a virtual environment at .peers/mitsuba (python3 -m venv), kept apart from
#      jaxphong's JAX so that the two never share one process;
#   3. pip-installs the pinned mitsuba + drjit and numpy into it.
set -euo pipefail

MITSUBA_VERSION=3.9.1
DRJIT_VERSION=1.5.0
NUMPY_VERSION=2.2.6
LIBLLVM=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="$ROOT/.peers/mitsuba"

# 1. LLVM 19 for Dr.Jit's LLVM backend.
if [ -e "$LIBLLVM" ]; then
    echo "libllvm19: present ($LIBLLVM)"
else
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    if ! apt-cache show libllvm19 >/dev/null 2>&1; then
        echo "libllvm19: unknown to apt, running apt-get update"
        $SUDO apt-get update
    fi
    echo "libllvm19: installing"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends libllvm19
    [ -e "$LIBLLVM" ] || { echo "libllvm19 installed but $LIBLLVM is missing" >&2; exit 1; }
fi

# 2. The virtual environment.
if [ -x "$VENV/bin/python" ]; then
    echo "venv: present ($VENV)"
else
    echo "venv: creating $VENV"
    mkdir -p "$(dirname "$VENV")"
    python3 -m venv "$VENV"
fi

# 3. The pinned packages (pip skips what is already installed at the pinned version).
want="mitsuba==$MITSUBA_VERSION drjit==$DRJIT_VERSION numpy==$NUMPY_VERSION"
if "$VENV/bin/python" - "$MITSUBA_VERSION" "$DRJIT_VERSION" "$NUMPY_VERSION" <<'EOF'
import sys
from importlib.metadata import version, PackageNotFoundError
try:
    ok = [version(p) for p in ("mitsuba", "drjit", "numpy")] == sys.argv[1:]
except PackageNotFoundError:
    ok = False
sys.exit(0 if ok else 1)
EOF
then
    echo "packages: present ($want)"
else
    echo "packages: installing $want"
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
    "$VENV/bin/python" -m pip install --quiet $want
fi

echo "mitsuba peer ready: $VENV/bin/python benchmarks/peers/mitsuba_peer.py fit SCENE.npz --out OUT.json"
