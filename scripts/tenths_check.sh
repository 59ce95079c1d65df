#!/bin/sh
# Model choice on time series (issue 16): each public recording split into
# alternate tenths (rows in tenths 1,3,5,7,9 of the log against 2,4,6,8,10),
# fitted on one set and evaluated on the other, both ways. Prints, per
# recording and direction, the held-out RMS of every fixed model and of
# --model auto (with the model it chose), and auto's excess over the best
# fixed model in per cent.
#
# Usage: sh scripts/tenths_check.sh [DATA_DIR]
#   DATA_DIR defaults to ../shared/data; FLUXCAL names the binary
#   (default target/release/fluxcal).
set -eu
data=${1:-../shared/data}
bin=${FLUXCAL:-target/release/fluxcal}
models="offset diag linear poly1 poly2 poly3"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

num() { tr ',{' '\n\n' | sed -n "s/^\"$1\":\([-0-9.eE+]*\)\$/\1/p" | head -n 1; }

# split FILE SKIP: $tmp/a.csv (odd tenths) and $tmp/b.csv (even tenths),
# each with the preamble and header.
split_tenths() {
    awk -v skip="$2" -v n="$(($(wc -l < "$1") - 1 - $2))" -v a="$tmp/a.csv" -v b="$tmp/b.csv" '
        NR <= skip + 1 { print > a; print > b; next }
        { k = int(10 * (NR - skip - 2) / n); if (k % 2 == 0) print > a; else print > b }' "$1"
}

row() {
    name=$1; file=$2; cols=$3; skip=$4; shift 4
    split_tenths "$file" "$skip"
    for dir in "a b" "b a"; do
        train=$(echo "$dir" | cut -d' ' -f1); test=$(echo "$dir" | cut -d' ' -f2)
        best=""; bestm=""; line=""
        for model in $models; do
            if "$bin" fit "$tmp/$train.csv" --skip-lines "$skip" --cols "$cols" --model "$model" --folds 0 -o "$tmp/c.json" "$@" > /dev/null 2>&1; then
                r=$("$bin" eval "$tmp/c.json" "$tmp/$test.csv" --skip-lines "$skip" --cols "$cols" --json "$@" 2>/dev/null | num rms_after)
                line="$line $(printf '%.5g' "$r")"
                if [ -z "$best" ] || awk -v r="$r" -v b="$best" 'BEGIN { exit !(r < b) }'; then best=$r; bestm=$model; fi
            else
                line="$line refused"
            fi
        done
        "$bin" fit "$tmp/$train.csv" --skip-lines "$skip" --cols "$cols" --model auto -o "$tmp/c.json" "$@" > /dev/null 2>&1
        chosen=$(sed -n 's/.*"model": *"\([^"]*\)".*/\1/p' "$tmp/c.json" | head -n 1)
        r=$("$bin" eval "$tmp/c.json" "$tmp/$test.csv" --skip-lines "$skip" --cols "$cols" --json "$@" 2>/dev/null | num rms_after)
        printf '| %s | %s→%s | %s | %s (%.5g) | %s (%.5g) | %+.1f %% |\n' "$name" "$train" "$test" \
            "$(echo "$line" | sed 's/^ //; s/ / | /g')" "$chosen" "$r" "$bestm" "$best" \
            "$(awk -v r="$r" -v b="$best" 'BEGIN { print 100 * (r / b - 1) }')"
    done
}

echo "| recording | fit→held out | offset | diag | linear | poly1 | poly2 | poly3 | auto (chose) | best fixed | auto vs best |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
b=$data/broad_myon_rotation
row "BROAD 01 slow" "$b/01_undisturbed_slow_rotation_A_derived.csv" mag_x_uT,mag_y_uT,mag_z_uT 0 --field 43.1 --units uT
row "BROAD 06 fast" "$b/06_undisturbed_fast_rotation_A_derived.csv" mag_x_uT,mag_y_uT,mag_z_uT 0 --field 43.1 --units uT
row "HMC5883L sphere" "$data/sensorfusion_hmc5883l_sphere/hmc5883l_compass_derived.csv" x_gauss,y_gauss,z_gauss 0 --field 1 --units G
for q in filtered noisy; do
    row "QMC5883L $q" "$data/qmc5883l_uncuyo/${q}_raw_data.csv" mx,my,mz 2 --field 1 --units counts
done
row "GyroLib IMU" "$data/gyrolib_calibration/calibrationGyroLib_derived.csv" Mx,My,Mz 0 --field 1 --units counts
