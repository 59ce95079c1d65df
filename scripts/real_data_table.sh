#!/bin/sh
# Runs fluxcal on every real recording in ../shared/data/ (see its README.md
# and each SOURCE.md) and prints the README's real-data table (Markdown).
#
# For each recording and model: samples, RMS of |m| - F before and |B| - F
# after calibration (paper eq. 8, in the reference's unit), in-sample,
# cross-validated with the default split (blocks for these time series) and
# with --cv-shuffle, and held out (fit on the first half of the log in time, evaluate on the second
# half), and the scale-free relative spread std/mean of |m| before and of |B|
# after (in-sample), which is the meaningful figure when the field is only
# known up to scale (--field 1), and the length R of the mean direction
# |mean(v/|v|)| of the raw and calibrated vectors: near 0 for directions
# spread over the sphere, near 1 when they all point one way. A calibration
# that sends R to 1 has collapsed the data onto one point (a degenerate fit
# whose small RMS means nothing).
#
# Usage: sh scripts/real_data_table.sh [DATA_DIR] [MODELS]
#   DATA_DIR defaults to ../shared/data, MODELS to "linear poly3" (add auto
#   where --model auto exists);
#   FLUXCAL names the binary (default target/release/fluxcal).
set -eu
data=${1:-../shared/data}
models=${2:-linear poly3}
bin=${FLUXCAL:-target/release/fluxcal}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# num KEY: the first value of KEY in a JSON object (serde_json prints keys in
# sorted order, so the top-level key comes before the nested ones of later keys).
num() { tr ',{' '\n\n' | sed -n "s/^\"$1\":\([-0-9.eE+]*\)\$/\1/p" | head -n 1; }

# relspread FILE COLS [SKIP]: std/mean of the magnitude of three named
# columns, the header on line SKIP + 1.
relspread() {
    awk -F, -v cols="$2" -v skip="${3:-0}" '
        NR <= skip { next }
        NR == skip + 1 { n = split(cols, c, ","); for (i = 1; i <= NF; i++) for (j = 1; j <= 3; j++) if ($i == c[j]) k[j] = i; next }
        { m = sqrt($(k[1])^2 + $(k[2])^2 + $(k[3])^2); s += m; ss += m * m; cnt++ }
        END { mean = s / cnt; printf "%.2f %%", 100 * sqrt((ss - cnt * mean * mean) / (cnt - 1)) / mean }' "$1"
}

# meandir FILE COLS [SKIP]: length of the mean unit vector of three named
# columns, the header on line SKIP + 1.
meandir() {
    awk -F, -v cols="$2" -v skip="${3:-0}" '
        NR <= skip { next }
        NR == skip + 1 { n = split(cols, c, ","); for (i = 1; i <= NF; i++) for (j = 1; j <= 3; j++) if ($i == c[j]) k[j] = i; next }
        { m = sqrt($(k[1])^2 + $(k[2])^2 + $(k[3])^2); if (m > 0) { x += $(k[1]) / m; y += $(k[2]) / m; z += $(k[3]) / m; cnt++ } }
        END { printf "%.3f", sqrt(x * x + y * y + z * z) / cnt }' "$1"
}

# row NAME FILE COLS SKIP REFERENCE-OPTIONS...: SKIP preamble lines precede
# the header (--skip-lines; the halves keep them too).
row() {
    name=$1; file=$2; cols=$3; skip=$4; shift 4
    n=$(($(wc -l < "$file") - 1 - skip))
    half=$((n / 2))
    head -n $((skip + half + 1)) "$file" > "$tmp/first.csv"
    { head -n $((skip + 1)) "$file"; tail -n +$((skip + half + 2)) "$file"; } > "$tmp/second.csv"
    for model in $models; do
        if ! fit=$("$bin" fit "$file" --skip-lines "$skip" --cols "$cols" --model "$model" -o "$tmp/cal.json" --json "$@" 2>"$tmp/err"); then
            # A refused fit is a result too: say why (first clause of the message).
            why=$(sed -n 's/.*: \(the [a-z0-9]* fit maps\)/\1/p; s/.*the data cannot determine/the data cannot determine/p' "$tmp/err" | head -n 1 | cut -d: -f1)
            printf '| %s | %s | %s | refused: %s | | | | | | | |\n' "$name" "$n" "$model" "${why:-$(head -c 120 "$tmp/err")}"
            continue
        fi
        # The applied file has no preamble: apply does not copy it.
        "$bin" apply "$tmp/cal.json" "$file" --skip-lines "$skip" --cols "$cols" -o "$tmp/applied.csv"  2>/dev/null
        "$bin" fit "$tmp/first.csv" --skip-lines "$skip" --cols "$cols" --model "$model" -o "$tmp/half.json" --json "$@" > /dev/null 2>&1
        ev=$("$bin" eval "$tmp/half.json" "$tmp/second.csv" --skip-lines "$skip" --cols "$cols" --json "$@" 2>/dev/null)
        chosen=$(echo "$fit" | sed -n 's/.*"model":"\([^"]*\)".*/\1/p')
        cv=$(echo "$fit" | num cv_rms)
        # The chosen model again, cross-validated on a shuffle of the rows.
        cvb=$("$bin" fit "$file" --skip-lines "$skip" --cols "$cols" --model "$chosen" --cv-shuffle --json "$@" 2>/dev/null | num cv_rms)
        printf '| %s | %s | %s | %.4g | %.4g | %s | %s | %.4g | %.4g | %s → %s | %s → %s |\n' \
            "$name" "$n" "$([ "$chosen" = "$model" ] && echo "$model" || echo "$model → $chosen")" \
            "$(echo "$fit" | num rms_before)" "$(echo "$fit" | num rms_after)" \
            "$([ -n "$cv" ] && printf '%.4g' "$cv" || echo n/a)" \
            "$([ -n "$cvb" ] && printf '%.4g' "$cvb" || echo n/a)" \
            "$(echo "$ev" | num rms_before)" "$(echo "$ev" | num rms_after)" \
            "$(relspread "$file" "$cols" "$skip")" "$(relspread "$tmp/applied.csv" "$cols")" \
            "$(meandir "$file" "$cols" "$skip")" "$(meandir "$tmp/applied.csv" "$cols")"
    done
}

echo "| recording | samples | model | RMS before | RMS after (in-sample) | RMS after (5-fold CV, default split: blocks here) | RMS after (5-fold CV, --cv-shuffle) | RMS before (2nd half) | RMS after (held out) | std/mean \|m\| → \|B\| | R raw → calibrated |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
b=$data/broad_myon_rotation
row "BROAD 01 slow (myon aktos-t, µT, --field 43.1)" "$b/01_undisturbed_slow_rotation_A_derived.csv" mag_x_uT,mag_y_uT,mag_z_uT 0 --field 43.1 --units uT
row "BROAD 06 fast (myon aktos-t, µT, --field 43.1)" "$b/06_undisturbed_fast_rotation_A_derived.csv" mag_x_uT,mag_y_uT,mag_z_uT 0 --field 43.1 --units uT
h=$data/sensorfusion_hmc5883l_sphere/hmc5883l_compass_derived.csv
row "HMC5883L sphere (G, --field 1)" "$h" x_gauss,y_gauss,z_gauss 0 --field 1 --units G
for q in filtered noisy; do
    # Two preamble lines precede the header.
    row "QMC5883L $q (counts, --field 1)" "$data/qmc5883l_uncuyo/${q}_raw_data.csv" mx,my,mz 2 --field 1 --units counts
done
row "GyroLib IMU (counts, --field 1)" "$data/gyrolib_calibration/calibrationGyroLib_derived.csv" Mx,My,Mz 0 --field 1 --units counts
