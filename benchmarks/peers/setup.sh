#!/usr/bin/env bash
# Build every peer's own environment under .peers/ (the benchmarks' peers: `python -m benchmarks`, `python -m benchmarks.texture_peers`).
#
#   bash benchmarks/peers/setup.sh
#
# Runs each benchmarks/peers/setup_*.sh present (each is idempotent and pins its versions),
# goes on past a failing one, and says at the end which failed: the benchmark reports a
# peer whose venv is missing as "not installed" rather than failing.
set -uo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
failed=()
shopt -s nullglob
scripts=("$HERE"/setup_*.sh)
if [ ${#scripts[@]} -eq 0 ]; then
    echo "no setup_*.sh under $HERE" >&2
    exit 1
fi
for script in "${scripts[@]}"; do
    echo "== $(basename "$script")"
    if ! bash "$script"; then
        echo "!! $(basename "$script") failed" >&2
        failed+=("$(basename "$script")")
    fi
done
if [ ${#failed[@]} -gt 0 ]; then
    echo "failed: ${failed[*]}" >&2
    exit 1
fi
echo "all peers ready"
