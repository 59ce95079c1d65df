#!/usr/bin/env bash
# Regenerates the figures of docs/ from the commands that make them, so that
# they show what today's code prints:
#
#   docs/fig5_symmetric_poly3.svg, docs/fig7_random_poly3.svg
#       `fluxcal demo` (the paper's Figs. 5 and 7: scalar error per
#       measurement before and after the poly3 calibration, seed 2013).
#
# Usage: scripts/figures.sh [BIN]   (default: target/release/fluxcal, built
# with `cargo build --release` if it is missing). Prints what it wrote;
# `git diff --stat docs/` then shows whether a figure changed.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/fluxcal}
if [ ! -x "$bin" ]; then
    cargo build --release -p fluxcal-cli --quiet
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

"$bin" demo --seed 2013 --out "$tmp/demo" >/dev/null
for fig in fig5_symmetric_poly3 fig7_random_poly3; do
    cp "$tmp/demo/$fig.svg" "docs/$fig.svg"
    echo "wrote docs/$fig.svg"
done
