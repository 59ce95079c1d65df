#!/usr/bin/env bash
# Golden outputs: runs ~45 fluxcal commands with the binary BIN and writes
# every stdout, stderr, exit code and written file into OUTDIR, so that two
# builds can be compared byte for byte:
#
#   scripts/golden.sh /path/to/old/fluxcal /tmp/golden-old
#   scripts/golden.sh target/release/fluxcal /tmp/golden-new
#   diff -r /tmp/golden-old /tmp/golden-new
#
# The datasets are simulated first with the same BIN, so a change in the
# simulator shows up too. Commands run inside OUTDIR with relative paths, so
# no output names the folder. A failing command is recorded (its exit code
# in NAME.rc), not fatal: refusals are part of the behaviour.
set -u
if [ $# -ne 2 ]; then
    echo "usage: $0 BIN OUTDIR" >&2
    exit 2
fi
BIN=$(realpath "$1")
OUT=$2
rm -rf "$OUT"
mkdir -p "$OUT"
cd "$OUT" || exit 1

# run NAME ARGS...: BIN ARGS > NAME.out 2> NAME.err, exit code in NAME.rc.
run() {
    local name=$1
    shift
    "$BIN" "$@" >"$name.out" 2>"$name.err"
    echo $? >"$name.rc"
}

# Datasets.
run sim_sym simulate -o sym.csv --truth sym_truth.json
run sim_sym_raw simulate --raw --step 90 --dwell 5 -o symraw.csv
run sim_rnd simulate --strategy random -n 2000 --seed 7 -o rnd.csv
run sim_rnd2 simulate --strategy random -n 1500 --seed 8 -o rnd2.csv
run sim_big simulate --strategy random -n 45000 --seed 3 -o big.csv
run sim_warm simulate --strategy random -n 6000 --temp-range 20,40 --seed 4 -o warm.csv
run sim_coil simulate --strategy coil --thermal --seed 5 -o coil.csv
run sim_coilfield simulate --strategy coil --thermal --thermal-field 44000 --seed 6 -o coilfield.csv
run sim_ideal simulate --strategy random -n 800 --sensor ideal --seed 9 -o ideal.csv

# Fits with each model.
for m in offset diag linear poly1 poly2 poly3 poly3,3,1; do
    run "fit_rnd_$m" fit rnd.csv --model "$m" -o "cal_rnd_$m.json"
done
run fit_orders fit rnd.csv --model linear --orders 2,1,3 --json
run fit_sym fit sym.csv --model poly3 -o cal_sym.json
run fit_symraw_avg fit symraw.csv --average-by position --model linear --json
run fit_robust fit rnd.csv --model linear --robust huber -o cal_huber.json
run fit_robust_json fit rnd.csv --model poly3 --robust huber --json
run fit_reject fit rnd.csv --model linear --reject-sigma 3 --json
run fit_robust_reject fit rnd.csv --model linear --robust huber --reject-sigma 4
run fit_folds fit rnd.csv --model poly2 --folds 10 --seed 3
run fit_blocks fit rnd.csv --model linear --cv-blocks --json
run fit_shuffle fit rnd.csv --model linear --cv-shuffle --folds 0
run fit_auto fit rnd.csv --model auto -o cal_auto.json
run fit_auto_json fit rnd.csv --model auto --folds 10 --seed 1 --json
for se in iid hac jackknife; do
    run "fit_se_$se" fit rnd.csv --model poly1 --se "$se" --json
done
run fit_big fit big.csv --model poly3 --json
run fit_big_nowarm fit big.csv --model linear --no-warm-start --folds 0 --json
run fit_temp fit warm.csv --model linear --temp-col T -o cal_temp.json
run fit_temp_json fit warm.csv --model poly1 --temp-col T --temp-order 2 --json
run fit_temp_terms fit warm.csv --model linear --temp-col T --temp-terms offset,scale,angles --json
run fit_time fit warm.csv --model linear --time-col t --json
run fit_temp_auto fit warm.csv --model auto --temp-col T --json
run fit_vector fit coil.csv --ref-cols bx,by,bz --model linear -o cal_vec.json
run fit_vector_temp fit coil.csv --ref-cols bx,by,bz --model linear --temp-col T -o cal_vec_temp.json
run fit_vector_json fit coil.csv --ref-cols bx,by,bz --model poly1 --json
run fit_vector_hac fit coil.csv --ref-cols bx,by,bz --model linear --se hac --json
run fit_coil_scalar_temp fit coilfield.csv --model linear --temp-col T
run fit_field fit ideal.csv --field 49000 --model linear --json
run fit_unit fit ideal.csv --field 1 --model diag
# Refusals and usage errors.
run fit_plane_err fit sym.csv --model poly3 --cols x,x,z
run fit_badmodel fit rnd.csv --model poly9
run fit_force fit symraw.csv --model poly3 --force --json

# Using the calibrations.
run eval_rnd eval cal_rnd_poly3.json rnd2.csv
run eval_rnd_json eval cal_rnd_linear.json rnd2.csv --json
run eval_temp eval cal_temp.json warm.csv --json
run eval_temp_extra eval cal_temp.json warm.csv --outside extrapolate
run eval_vec eval cal_vec.json coil.csv --ref-cols bx,by,bz
run eval_vec_temp eval cal_vec_temp.json coil.csv --ref-cols bx,by,bz --json
run apply_rnd apply cal_rnd_poly3.json rnd2.csv -o applied_rnd.csv
run apply_temp apply cal_temp.json warm.csv -o applied_temp.csv
run apply_vec apply cal_vec_temp.json coil.csv -o applied_vec.csv
run export_c export cal_rnd_poly3.json --lang c
run export_c32 export cal_temp.json --lang c --precision f32
run export_rust export cal_vec.json --lang rust --name compass
run report_rnd report cal_auto.json rnd.csv --out report_rnd --json
run report_temp report cal_temp.json warm.csv --out report_temp
exit 0
