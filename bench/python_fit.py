#!/usr/bin/env python3
"""fluxcal.fit from numpy against the Rust library's in-memory fit and
against bench/scipy_fit.py's scipy implementation, in one process.

    python bench/python_fit.py [N] [REPEATS]      (defaults: 1000000, 9)

Needs the package installed (scripts/test.sh builds it into target/pyenv;
run with target/pyenv/bin/python) and scipy. The samples are the
benchmarks' CSV (`gen_samples N FILE 1`), read with fluxcal.read_csv into
C-contiguous float64 arrays. Per repeat, interleaved so that both see the
same load: `fluxcal._fluxcal._time_calibrate` (the library's `calibrate`, timed in
Rust around the call, no Python in the loop) and `fluxcal.fit(m, f,
model="poly3")` timed with perf_counter around the Python call (array
borrow, GIL release, fit, result objects). Then scipy's least_squares call
on the same file (its own loader; its fit alone is timed, as in
compare_scipy.sh), best of 2. Prints one JSON line.
"""
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import fluxcal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import scipy_fit  # noqa: E402


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 9
    subprocess.run(["cargo", "build", "--release", "--quiet", "-p", "fluxcal", "--example", "gen_samples"],
                   cwd=ROOT, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        csv = os.path.join(tmp, "samples.csv")
        subprocess.run([str(ROOT / "target/release/examples/gen_samples"), str(n), csv, "1"], check=True,
                       capture_output=True)
        m, f = fluxcal.read_csv(csv)
        fluxcal.fit(m, f, model="poly3")  # warm-up: page faults, thread pool
        rust, py = [], []
        for _ in range(repeats):
            rust += fluxcal._fluxcal._time_calibrate(m, f, model="poly3", repeats=1)
            t = time.perf_counter()
            cal = fluxcal.fit(m, f, model="poly3")
            py.append(time.perf_counter() - t)
        scipy = []
        for _ in range(2):
            sys.argv = ["scipy_fit.py", csv]
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                scipy_fit.main()
            scipy.append(json.loads(out.getvalue()))
    best_scipy = min(scipy, key=lambda r: r["fit_s"])
    print(json.dumps({
        "n": n,
        "repeats": repeats,
        "rust_calibrate_s": {"min": min(rust), "median": statistics.median(rust)},
        "python_fit_s": {"min": min(py), "median": statistics.median(py)},
        "python_over_rust": {"min": min(py) / min(rust),
                             "median": statistics.median(py) / statistics.median(rust)},
        "scipy_fit_s": best_scipy["fit_s"],
        "scipy_over_python": best_scipy["fit_s"] / min(py),
        "rms_after": {"fluxcal": cal.report["rms_after"], "scipy": best_scipy["rms_after"]},
        "load_avg_1min": os.getloadavg()[0],
    }))


if __name__ == "__main__":
    main()
