#!/usr/bin/env python3
"""Checks fluxcal's standard errors on the public recordings (issue 19).

For each recording: fits the whole log (reported standard errors, the
default method and the iid ones), then

* the half split: the even tenths of the rows and the odd tenths, each
  fitted alone; z = (a - b) / sqrt(se_a^2 + se_b^2) for the offsets and
  angles (should look like N(0, 1): |z| <= 4);
* a moving-block bootstrap: 40 resamples of the log made of blocks of
  200-500 consecutive rows (length and start uniform, seeded), each
  fitted; the spread (standard deviation) of each parameter over the
  resamples divided by the reported standard error (should be 0.5-2).

Only python3's standard library and the built binary's --json.

Usage: python3 scripts/se_check.py [DATA_DIR] [--se METHOD] [--model MODEL]
  DATA_DIR defaults to ../shared/data; FLUXCAL names the binary (default
  target/release/fluxcal). Prints a Markdown table.
"""
import csv
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile

BIN = os.environ.get("FLUXCAL", "target/release/fluxcal")
PARAMS = [("Er1", "offset", 0), ("Er2", "offset", 1), ("Er3", "offset", 2),
          ("alpha", "alpha_deg", None), ("beta", "beta_deg", None), ("gamma", "gamma_deg", None)]


def recordings(data):
    b = os.path.join(data, "broad_myon_rotation", "01_undisturbed_slow_rotation_A_derived.csv")
    return [
        ("GyroLib IMU", os.path.join(data, "gyrolib_calibration", "calibrationGyroLib_derived.csv"),
         0, ("Mx", "My", "Mz"), ["--field", "1"], 1),
        ("QMC5883L filtered", os.path.join(data, "qmc5883l_uncuyo", "filtered_raw_data.csv"),
         2, ("mx", "my", "mz"), ["--field", "1"], 1),
        ("BROAD 01 (every 5th row)", b, 0, ("mag_x_uT", "mag_y_uT", "mag_z_uT"),
         ["--field", "43.1", "--units", "uT"], 5),
        ("HMC5883L sphere", os.path.join(data, "sensorfusion_hmc5883l_sphere", "hmc5883l_compass_derived.csv"),
         0, ("x_gauss", "y_gauss", "z_gauss"), ["--field", "1", "--units", "G"], 1),
    ]


def read_rows(path, skip, cols, every):
    with open(path, newline="") as fh:
        for _ in range(skip):
            fh.readline()
        r = csv.DictReader(fh)
        rows = [(row[cols[0]], row[cols[1]], row[cols[2]]) for row in r]
    return rows[::every]


def fit(rows, extra, tmp, name, se):
    path = os.path.join(tmp, name + ".csv")
    with open(path, "w") as fh:
        fh.write("x,y,z\n")
        fh.writelines(f"{a},{b},{c}\n" for a, b, c in rows)
    out = subprocess.run([BIN, "fit", path, "--json", "--folds", "0", "--se", se] + extra,
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def values(v):
    p, u = v["params"], v["uncertainty"]
    val = [p[k][i] if i is not None else p[k] for _, k, i in PARAMS]
    se = [u[k][i] if i is not None else u[k] for _, k, i in PARAMS]
    return val, se


def main():
    args = sys.argv[1:]
    se, model = "auto", "linear"
    if "--se" in args:
        i = args.index("--se")
        se = args[i + 1]
        del args[i:i + 2]
    if "--model" in args:
        i = args.index("--model")
        model = args[i + 1]
        del args[i:i + 2]
    data = args[0] if args else "../shared/data"
    rng = random.Random(19)
    print(f"model {model}, --se {se}")
    print("| recording | rows | method (lags, N_eff) | half-split z: Er1 Er2 Er3 α β γ | bootstrap spread / SE: Er1 Er2 Er3 α β γ | iid: half-split z | iid: spread / SE |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, skip, cols, extra, every in recordings(data):
            extra = extra + ["--model", model]
            rows = read_rows(path, skip, cols, every)
            n = len(rows)
            full = fit(rows, extra, tmp, "full", se)
            iid = fit(rows, extra, tmp, "full", "iid")
            dep = full["uncertainty"].get("dependence")
            how = "iid" if dep is None else (
                f"{dep['method']} ({dep.get('lags', dep.get('blocks'))}, {dep['effective_samples']:.0f})")
            tenth = [k * 10 // n for k in range(n)]
            even = [r for r, t in zip(rows, tenth) if t % 2 == 0]
            odd = [r for r, t in zip(rows, tenth) if t % 2 == 1]
            zs = {}
            for label, method in (("rep", se), ("iid", "iid")):
                a, sa = values(fit(even, extra, tmp, "even", method))
                b, sb = values(fit(odd, extra, tmp, "odd", method))
                zs[label] = [(x - y) / (ex * ex + ey * ey) ** 0.5 for x, y, ex, ey in zip(a, b, sa, sb)]
            boot = []
            for _ in range(40):
                res = []
                while len(res) < n:
                    length = rng.randint(200, 500)
                    start = rng.randrange(0, n - length)
                    res.extend(rows[start:start + length])
                boot.append(values(fit(res[:n], extra, tmp, "boot", "iid"))[0])
            spread = [statistics.stdev(b[j] for b in boot) for j in range(len(PARAMS))]
            _, se_rep = values(full)
            _, se_iid = values(iid)
            fmt = lambda xs, f: " ".join(f.format(x) for x in xs)
            print(f"| {name} | {n} | {how} | {fmt(zs['rep'], '{:+.1f}')} | "
                  f"{fmt([s / e for s, e in zip(spread, se_rep)], '{:.2f}')} | "
                  f"{fmt(zs['iid'], '{:+.1f}')} | {fmt([s / e for s, e in zip(spread, se_iid)], '{:.1f}')} |",
                  flush=True)


if __name__ == "__main__":
    main()
