#!/usr/bin/env bash
# fluxcal against numpy + scipy.optimize.least_squares(method="lm") on the
# same poly3 problem: the same CSV (a simulated poly3 sensor, paper Table I
# parameters, random orientations, 49,000 nT reference, 1 nT noise), the
# same 18-parameter model, times and RMS of both.
#
#   bench/compare_scipy.sh [N] [REPEATS]     (defaults: 300000, 3)
#
# Then the same for a robust fit: `fluxcal fit --robust huber` against
# scipy's least_squares(loss="huber") after its least-squares fit (see
# bench/scipy_fit.py --huber), on the same samples.
#
# The ratio compares the whole `fluxcal fit` process (start-up, CSV parse,
# linear start, LM, writing the calibration) with scipy's least_squares call
# alone (CSV load and start excluded). Each side is run REPEATS times and the
# best time is kept: the machine may be shared. Installs numpy and scipy with
# pip if they are missing.
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-300000}
REPEATS=${2:-3}
WORK=${TMPDIR:-/tmp}/fluxcal-compare-$$
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT

python3 -c 'import numpy, scipy' 2>/dev/null || python3 -m pip install --quiet numpy scipy

cargo build --release --quiet --bin fluxcal --example gen_samples
FLUXCAL=target/release/fluxcal
CSV="$WORK/samples.csv"
target/release/examples/gen_samples "$N" "$CSV" 1

# Timed from Python (a monotonic clock around the process, no shell
# start-up in the figure); the best of REPEATS runs.
time_fluxcal() {
python3 - "$FLUXCAL" "$CSV" "$WORK" "$REPEATS" "$@" <<'PY'
import subprocess, sys, time
fluxcal, csv, work, repeats = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
extra, name = sys.argv[5:], "fluxcal_robust" if sys.argv[5:] else "fluxcal"
best = None
for _ in range(repeats):
    with open(f"{work}/{name}.json", "w") as out:
        t = time.perf_counter()
        subprocess.run([fluxcal, "fit", csv, "--model", "poly3", "--json", "-o", f"{work}/cal.json"] + extra,
                       stdout=out, check=True)
        dt = time.perf_counter() - t
    best = dt if best is None else min(best, dt)
print(best)
PY
}
best_fluxcal=$(time_fluxcal)

best_scipy=""
for _ in $(seq "$REPEATS"); do
  # OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE, where set for old OpenBLAS builds,
  # slow a current numpy: unset for this command only.
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 bench/scipy_fit.py "$CSV" >"$WORK/scipy.json"
  t=$(python3 -c "import json; print(json.load(open('$WORK/scipy.json'))['fit_s'])")
  best_scipy=$(python3 -c "b='$best_scipy'; print(min(float(b), $t) if b else $t)")
done

python3 - "$WORK/fluxcal.json" "$WORK/scipy.json" "$best_fluxcal" "$best_scipy" <<'PY'
import json, sys
fx = json.load(open(sys.argv[1])); sp = json.load(open(sys.argv[2]))
tf, ts = float(sys.argv[3]), float(sys.argv[4])
print(f"samples:                     {fx['n']}")
full = [st for st in fx['stages'] if st['samples'] == fx['n']]
warm = [st for st in fx['stages'] if st['samples'] != fx['n']]
passes = ", ".join(f"{st['model']} {st['iterations']}" for st in full if st['model'] != 'ellipsoid')
how = f"LM iterations on all samples: {passes}"
if warm:
    how += f"; warm start on {warm[0]['samples']} samples: {sum(st['iterations'] for st in warm)}"
print(f"fluxcal fit (whole process): {tf:8.3f} s   RMS {fx['rms_before']:.3f} -> {fx['rms_after']:.6f} nT  ({how})")
print(f"scipy least_squares(lm):     {ts:8.3f} s   RMS {sp['rms_before']:.3f} -> {sp['rms_after']:.6f} nT  ({sp['nfev']} evaluations; CSV load {sp['load_s']:.2f} s not counted)")
print(f"ratio scipy / fluxcal:       {ts / tf:8.1f} x")
PY

# The robust fit: Huber weights on both sides.
best_robust=$(time_fluxcal --robust huber)
best_scipy_robust=""
for _ in $(seq "$REPEATS"); do
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 bench/scipy_fit.py "$CSV" --huber >"$WORK/scipy_robust.json"
  t=$(python3 -c "import json; print(json.load(open('$WORK/scipy_robust.json'))['fit_s'])")
  best_scipy_robust=$(python3 -c "b='$best_scipy_robust'; print(min(float(b), $t) if b else $t)")
done
python3 - "$WORK/fluxcal_robust.json" "$WORK/scipy_robust.json" "$best_robust" "$best_scipy_robust" <<'PY'
import json, sys
fx = json.load(open(sys.argv[1])); sp = json.load(open(sys.argv[2]))
tf, ts = float(sys.argv[3]), float(sys.argv[4])
rb = fx["robust"]
print(f"fluxcal fit --robust huber:  {tf:8.3f} s   RMS {fx['rms_after']:.6f} nT, robust scale {rb['scale']:.6f} nT ({rb['fits']} fits, {len(rb['downweighted'])} down-weighted)")
print(f"scipy lm + huber (trf):      {ts:8.3f} s   RMS {sp['rms_after']:.6f} nT, robust scale {sp['scale']:.6f} nT (huber call {sp['huber_s']:.3f} s, {sp['nfev']} evaluations)")
print(f"ratio scipy / fluxcal:       {ts / tf:8.1f} x")
PY
