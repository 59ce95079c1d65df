#!/usr/bin/env bash
# CPU time (user + system, whole process) and peak RSS of the temperature
# and vector-reference fits beside the static scalar fit of the same order
# (issue 17 item 4), for one or more fluxcal binaries, interleaved:
#
#   bench/covariates_measure.sh [-d DATADIR] [-n SIZES] BIN [BIN...]
#
# DATADIR (default /tmp/bench) holds tempN.csv (`fluxcal simulate --strategy
# random -n N --temp-range 0,40`) and coilN.csv (`fluxcal simulate --strategy
# coil --directions N/1000 --magnitudes 1000`) for N in SIZES (default
# "1e6 1e7"). Per size and model (linear, poly3): the static fit of
# tempN.csv, the same with --temp-col T, the scalar fit of coilN.csv, the
# same with --ref-cols bx,by,bz; all --folds 0 (the CV is timed elsewhere).
# Each line: size, command, binary, elapsed s, CPU s, peak RSS MB.
set -euo pipefail
data=/tmp/bench
sizes="1e6 1e7"
while getopts "d:n:" o; do
    case $o in
    d) data=$OPTARG ;;
    n) sizes=$OPTARG ;;
    *) echo "usage: $0 [-d DATADIR] [-n SIZES] BIN [BIN...]" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
[ $# -ge 1 ] || { echo "usage: $0 [-d DATADIR] [-n SIZES] BIN [BIN...]" >&2; exit 2; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
run() { # label bin args...
    local label=$1 bin=$2
    shift 2
    /usr/bin/time -o "$work/t" -f "%e %U %S %M" "$bin" "$@" >/dev/null 2>"$work/err" || {
        echo "failed: $bin $*" >&2; cat "$work/err" >&2; return 1; }
    read -r e u s m <"$work/t"
    awk -v sz="$size" -v l="$label" -v b="$bin" -v e="$e" -v u="$u" -v s="$s" -v m="$m" \
        'BEGIN { printf "%s\t%-22s\t%s\t%.2f\t%.2f\t%.1f\n", sz, l, b, e, u + s, m / 1024 }'
}
printf "size\tcommand\tbinary\telapsed_s\tcpu_s\tpeak_rss_mb\n"
for size in $sizes; do
    temp="$data/temp$size.csv"; coil="$data/coil$size.csv"
    for f in "$temp" "$coil"; do [ -f "$f" ] || { echo "no $f" >&2; exit 1; }; done
    for model in linear poly3; do
        for bin in "$@"; do run "$model static" "$bin" fit "$temp" --model $model --folds 0 -o "$work/c.json"; done
        for bin in "$@"; do run "$model +T" "$bin" fit "$temp" --model $model --folds 0 --temp-col T -o "$work/c.json"; done
        for bin in "$@"; do run "$model coil scalar" "$bin" fit "$coil" --model $model --folds 0 -o "$work/c.json"; done
        for bin in "$@"; do run "$model coil vector" "$bin" fit "$coil" --model $model --folds 0 --ref-cols bx,by,bz -o "$work/c.json"; done
    done
done
