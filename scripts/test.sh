#!/usr/bin/env bash
# All the tests, Rust and Python, on a machine with the Rust toolchain and
# python3 (and the network to crates.io and PyPI on the first run):
#
#   1. cargo test --release (library and CLI; needs no Python);
#   2. a virtual environment in target/pyenv with the pinned test
#      requirements (crates/fluxcal-py/requirements-test.txt), created once
#      and re-installed only when that file or the Python changes;
#   3. the Python package built in release mode and installed into it
#      (maturin develop: incremental, so a re-run rebuilds only what changed);
#   4. pytest on crates/fluxcal-py/tests, against the CLI built in step 1.
#
# PYTHON selects the interpreter (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

cargo test --release
# The CLI the Python tests compare against (built by step 1 already; this
# is a no-op then).
cargo build --release -p fluxcal-cli --quiet

python=${PYTHON:-python3}
venv="$root/target/pyenv"
req="$root/crates/fluxcal-py/requirements-test.txt"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import sys' 2>/dev/null; then
    rm -rf "$venv"
    if ! "$python" -m venv "$venv" 2>/dev/null; then
        # Debian's python3 keeps venv in a separate package.
        if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
            echo "scripts/test.sh: installing python3-venv" >&2
            apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
            rm -rf "$venv"
            "$python" -m venv "$venv"
        else
            echo "scripts/test.sh: '$python -m venv' failed: install the venv module (Debian: apt-get install python3-venv)" >&2
            exit 1
        fi
    fi
fi
stamp="$venv/.requirements.sha256"
want=$( (cat "$req"; "$venv/bin/python" -VV) | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
    echo "$want" > "$stamp"
fi

# Build and install the package (release profile, the workspace's target/).
(cd crates/fluxcal-py && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" \
    "$venv/bin/maturin" develop --release --quiet)

FLUXCAL_BIN="$root/target/release/fluxcal" "$venv/bin/python" -m pytest crates/fluxcal-py/tests -q
