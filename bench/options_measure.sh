#!/usr/bin/env bash
# CPU time (user + system, whole process) and peak RSS of the options of
# issue 17 beside the plain fit, for one or more fluxcal binaries:
#
#   bench/options_measure.sh [-d DATADIR] [-n SIZES] BIN [BIN...]
#
# DATADIR (default /tmp/bench) holds s1e6.csv and s1e7.csv (made by
# `cargo run --release --example gen_samples`, see BENCHMARKS.md "Data");
# SIZES (default "1e6 1e7") picks which. For each size the binaries run the
# same commands in turn, command by command (interleaved, so that a change
# of the machine's load falls on both), the plain fit first and last:
#
#   fit sN.csv --model poly3 --folds 0 -o calN.json        (for report)
#   fit sN.csv --model poly3 --folds 0 --json              (plain)
#   ... --robust huber, --reject-sigma 4, both, --folds 5, --model auto,
#   report calN.json sN.csv --out rep --json, the plain fit again;
#   with -c also the candidates of auto, each as --model M --folds K.
#
# Each line: size, command label, binary, elapsed s, CPU s (user + sys),
# peak RSS MB. Output to standard output goes to /dev/null (the --json is
# written, not kept). Run under `nice -n 19` on a shared machine.
set -euo pipefail
data=/tmp/bench
sizes="1e6 1e7"
candidates=""
while getopts "d:n:c:" o; do
    case $o in
    d) data=$OPTARG ;;
    n) sizes=$OPTARG ;;
    c) candidates=$OPTARG ;;
    *) echo "usage: $0 [-d DATADIR] [-n SIZES] [-c 'MODELS:FOLDS'] BIN [BIN...]" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
if [ $# -lt 1 ]; then
    echo "usage: $0 [-d DATADIR] [-n SIZES] [-c 'MODELS:FOLDS'] BIN [BIN...]" >&2
    exit 2
fi
bins=("$@")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
run() { # label bin args...
    local label=$1 bin=$2
    shift 2
    /usr/bin/time -o "$work/t" -f "%e %U %S %M" "$bin" "$@" >/dev/null 2>"$work/err" || {
        echo "failed: $bin $*" >&2
        cat "$work/err" >&2
        return 1
    }
    read -r e u s m <"$work/t"
    awk -v sz="$size" -v l="$label" -v b="$bin" -v e="$e" -v u="$u" -v s="$s" -v m="$m" \
        'BEGIN { printf "%s\t%-22s\t%s\t%.2f\t%.2f\t%.1f\n", sz, l, b, e, u + s, m / 1024 }'
}
printf "size\tcommand\tbinary\telapsed_s\tcpu_s\tpeak_rss_mb\n"
for size in $sizes; do
    csv="$data/s$size.csv"
    [ -f "$csv" ] || { echo "no $csv" >&2; exit 1; }
    for i in "${!bins[@]}"; do
        "${bins[$i]}" fit "$csv" --model poly3 --folds 0 -o "$work/cal$i.json" >/dev/null
    done
    each() { # label args...
        local label=$1
        shift
        for i in "${!bins[@]}"; do
            local args=("$@")
            args=("${args[@]//@CAL@/$work/cal$i.json}")
            args=("${args[@]//@REP@/$work/rep$i}")
            run "$label" "${bins[$i]}" "${args[@]}"
        done
    }
    each plain fit "$csv" --model poly3 --folds 0 --json
    each huber fit "$csv" --model poly3 --folds 0 --robust huber --json
    each reject4 fit "$csv" --model poly3 --folds 0 --reject-sigma 4 --json
    each huber+reject4 fit "$csv" --model poly3 --folds 0 --robust huber --reject-sigma 4 --json
    each folds5 fit "$csv" --model poly3 --folds 5 --json
    each auto fit "$csv" --model auto --json
    if [ -n "$candidates" ]; then
        folds=${candidates#*:}
        for mdl in ${candidates%:*}; do
            each "cv:$mdl" fit "$csv" --model "$mdl" --folds "$folds" --json
        done
    fi
    each report report @CAL@ "$csv" --out @REP@ --json
    each plain-again fit "$csv" --model poly3 --folds 0 --json
done
