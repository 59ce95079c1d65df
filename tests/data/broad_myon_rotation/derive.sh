#!/bin/sh
# Derives 01_slow_rotation_mag_every10.csv from the BROAD trial 01 CSV
# conversion in ../shared/data/broad_myon_rotation/ (itself a conversion of
# data_mat/01_undisturbed_slow_rotation_A.mat of https://github.com/dlaidig/broad).
# Keeps the time and the magnetometer columns and the movement flag, and every
# 10th sample (285.714 Hz -> 28.57 Hz), so that the copy stays small (about
# 0.2 MB instead of 7.4 MB). The values are not changed.
# Usage: sh tests/data/broad_myon_rotation/derive.sh ../shared/data/broad_myon_rotation/01_undisturbed_slow_rotation_A_derived.csv
set -eu
src=${1:?path to 01_undisturbed_slow_rotation_A_derived.csv}
out=$(dirname "$0")/01_slow_rotation_mag_every10.csv
awk -F, 'NR == 1 { print $1 "," $2 "," $3 "," $4 "," $15; next }
         (NR - 2) % 10 == 0 { print $1 "," $2 "," $3 "," $4 "," $15 }' "$src" > "$out.tmp"
mv "$out.tmp" "$out"
