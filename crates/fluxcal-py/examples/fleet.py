"""A simulated fleet calibrated on a Dask LocalCluster: the README's example.

    python crates/fluxcal-py/examples/fleet.py [N_SENSORS] [WORKDIR]

simulates N_SENSORS (default 200) sensors with `fluxcal simulate`, each
with its own random parameters drawn from its seed (`random_sensor`),
calibrates the folder with `fluxcal.fleet.calibrate_folder` on a
LocalCluster of 2 workers, writes WORKDIR/table.csv and prints the table's
summary and the wall times. The `fluxcal` binary is $FLUXCAL_BIN, else
target/release/fluxcal of this checkout, else `fluxcal` on PATH.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]


def fluxcal_bin():
    """The CLI to simulate with."""
    if os.environ.get("FLUXCAL_BIN"):
        return os.environ["FLUXCAL_BIN"]
    built = ROOT / "target" / "release" / "fluxcal"
    if built.exists():
        return str(built)
    found = shutil.which("fluxcal")
    if found is None:
        raise RuntimeError("no fluxcal binary: cargo build --release, or set FLUXCAL_BIN")
    return found


def random_sensor(seed):
    """Sensor parameters (paper Table I layout, nT) drawn from `seed`: scale
    factors 1 ± 4 %, nonlinear coefficients up to about the simulated
    MAG3300's (±2 % of scale across ±50 000 nT), angles within ±0.5°,
    offsets within ±1500 nT."""
    r = np.random.default_rng(seed)
    k = [
        [
            1.0 + r.uniform(-0.04, 0.04),
            r.uniform(-5e-7, 5e-7),
            r.uniform(-8e-12, 8e-12),
            r.uniform(-2e-20, 2e-20),
        ]
        for _ in range(3)
    ]
    alpha, beta, gamma = r.uniform(-0.5, 0.5, 3)
    return {
        "k": k,
        "alpha_deg": float(alpha),
        "beta_deg": float(beta),
        "gamma_deg": float(gamma),
        "offset": [float(x) for x in r.uniform(-1500, 1500, 3)],
    }


def simulate_fleet(folder, n_sensors, samples=2000, first_seed=1):
    """Writes folder/sensor_NNN.csv for seeds first_seed.. (random rotation,
    `samples` samples at 20 Hz, the mag3300 bench with the seed's sensor);
    returns the paths."""
    folder = Path(folder)
    params_dir = folder / "params"
    params_dir.mkdir(parents=True, exist_ok=True)
    exe = fluxcal_bin()
    paths = []
    for i in range(n_sensors):
        seed = first_seed + i
        p = params_dir / f"sensor_{seed:03d}.json"
        p.write_text(json.dumps(random_sensor(seed)))
        out = folder / f"sensor_{seed:03d}.csv"
        subprocess.run(
            [exe, "simulate", "--strategy", "random", "-n", str(samples),
             "--params", str(p), "--seed", str(seed), "-o", str(out)],
            check=True, capture_output=True,
        )
        paths.append(out)
    return paths


def main():
    from dask.distributed import Client, LocalCluster

    from fluxcal.fleet import calibrate_folder

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    work = Path(sys.argv[2] if len(sys.argv) > 2 else "fleet")
    t0 = time.perf_counter()
    simulate_fleet(work / "csv", n)
    t1 = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster, Client(cluster) as client:
        t2 = time.perf_counter()
        table = calibrate_folder(work / "csv", work / "cal", client=client, model="poly3")
        t3 = time.perf_counter()
    table.to_csv(work / "table.csv", index=False)
    ok = table[table.error.isna()]
    cols = ["sensor", "model", "n", "rms_before", "rms_after", "cv_rms", "coverage", "error"]
    print(table[cols].head(5).to_string(index=False))
    print(f"{len(table)} sensors, {len(ok)} fitted, {len(table) - len(ok)} failed; coverage levels: "
          f"{table.coverage.value_counts(dropna=False).to_dict()}")
    for col in ["rms_before", "rms_after", "cv_rms"]:
        q = ok[col].quantile([0.0, 0.5, 1.0]).to_list()
        print(f"  {col}: min {q[0]:.3f}, median {q[1]:.3f}, max {q[2]:.3f} nT")
    print(f"simulate {n} sensors (CLI): {t1 - t0:.2f} s; LocalCluster start: {t2 - t1:.2f} s; "
          f"calibrate_folder on 2 workers: {t3 - t2:.2f} s; table: {work / 'table.csv'}")


if __name__ == "__main__":
    main()
