"""Calibrating a fleet: one CSV per sensor, on a Dask cluster or locally.

    >>> from dask.distributed import Client, LocalCluster
    >>> from fluxcal.fleet import calibrate_folder
    >>> with LocalCluster(n_workers=2, threads_per_worker=1) as cluster, Client(cluster) as client:
    ...     table = calibrate_folder("fleet/", "cal/", client=client, model="poly3")

Each sensor's file is one Dask task (`calibrate_file`): the worker reads
it with fluxcal's own CSV reader, fits it (rayon threads, GIL released),
writes ``<out_dir>/<sensor>.json`` (the file `fluxcal fit -o` writes) and
returns one table row. A sensor that fails gives a row with its error;
it never stops the others. On a real cluster, `folder` and `out_dir` must
be paths every worker sees (a shared file system); the code is the same.
"""

import math
import os
from pathlib import Path

import fluxcal

#: Columns of the table `calibrate_folder` returns.
COLUMNS = [
    "sensor",
    "model",
    "n",
    "rms_before",
    "rms_after",
    "cv_rms",
    "coverage",
    "converged",
    "error",
    "calibration",
]


def _row(path, result, out_dir, model):
    """The table row of one sensor's result (a Calibration or an error),
    writing its calibration file."""
    sensor = Path(path).stem
    row = {
        "sensor": sensor,
        "model": model,
        "n": 0,
        "rms_before": math.nan,
        "rms_after": math.nan,
        "cv_rms": math.nan,
        "coverage": None,
        "converged": False,
        "error": None,
        "calibration": None,
    }
    if isinstance(result, Exception):
        row["error"] = f"{type(result).__name__}: {result}"
        return row
    out = Path(out_dir) / f"{sensor}.json"
    try:
        result.save(out)
    except fluxcal.Error as e:
        row["error"] = f"{type(e).__name__}: {e}"
        return row
    report = result.report
    row.update(
        model=report["model"],
        n=report["n"],
        rms_before=report["rms_before"],
        rms_after=report["rms_after"],
        cv_rms=math.nan if report["cv_rms"] is None else report["cv_rms"],
        coverage=report["coverage"]["level"],
        converged=report["converged"],
        calibration=str(out),
    )
    return row


def calibrate_file(path, out_dir, model="poly3", **options):
    """Fit one sensor's CSV file and write its calibration file.

    `path` is the CSV (columns x, y, z, f by default; `cols=`, `ref_col=`,
    `field=`, `skip_lines=`, `skip_bad=` and the fit options as for
    `fluxcal.fit_many`), the sensor's name is the file name without
    extension, and the calibration goes to ``<out_dir>/<sensor>.json``.
    Returns a dict with the keys of `COLUMNS`; on failure "error" holds the
    exception's class and message and the figures are NaN.
    """
    # fit_many returns the error instead of raising it: one code path.
    result = fluxcal.fit_many([os.fspath(path)], model=model, **options)[0]
    return _row(path, result, out_dir, model)


def calibrate_folder(folder, out_dir, client=None, model="poly3", pattern="*.csv", **options):
    """Calibrate every ``folder/<pattern>`` file into a pandas DataFrame.

    One row per sensor (columns `COLUMNS`, sorted by sensor name) and one
    calibration file per fitted sensor in `out_dir` (created if missing).
    With a `dask.distributed.Client`, each file is one task on the cluster;
    without one, all files are fitted in this process by `fluxcal.fit_many`'s
    threads. Other keyword arguments go to `fluxcal.fit_many` (folds, seed,
    robust, field, cols, ...).
    """
    import pandas as pd

    paths = sorted(str(p) for p in Path(folder).glob(pattern))
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    if client is None:
        results = fluxcal.fit_many(paths, model=model, **options)
        rows = [_row(p, r, out_dir, model) for p, r in zip(paths, results)]
    else:
        # pure=False: a file may change between two calls with the same name.
        futures = client.map(
            calibrate_file, paths, out_dir=str(out_dir), model=model, pure=False, **options
        )
        rows = client.gather(futures)
    return pd.DataFrame(rows, columns=COLUMNS)
