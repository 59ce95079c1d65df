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

The sensor's name, and so its calibration file, is its file's path below
`folder` without the extension (`fleet/a/s.csv` is sensor ``a/s``, written
to ``<out_dir>/a/s.json``), decided for all files before any is written by
`output_names`: no two sensors of one run share a calibration file.
"""

import math
import os
import unicodedata
from pathlib import Path, PurePosixPath

import fluxcal

#: Longest name, in bytes, of a folder or calibration file that
#: `output_names` derives from an input's path (``.json`` included).
MAX_NAME_BYTES = 100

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


def _component(name, limit):
    """One path component of an output name: control characters (which
    some file systems refuse) and separators written ``_``, at most `limit`
    bytes of UTF-8, cut at a character's boundary."""
    clean = "".join(
        "_" if unicodedata.category(c) == "Cc" or c in "/\\" else c for c in name
    )
    if clean in ("", ".", ".."):
        clean = clean.replace(".", "_") or "_"
    raw = clean.encode("utf-8")[:limit]
    return raw.decode("utf-8", errors="ignore")


def output_names(paths, folder):
    """The sensor name of each input path, in order: the path below
    `folder` without its extension, in POSIX form (``a/s`` for
    ``folder/a/s.csv``; a path outside `folder` gives its file name), whose
    calibration file is ``<out_dir>/<sensor>.json``.

    Each folder and file name is bounded (`MAX_NAME_BYTES` with ``.json``)
    and has control characters replaced. Names that would clash, compared
    ignoring case as case-insensitive file systems do (``s.csv`` and
    ``s.CSV``, ``S.csv``, or two long names cut to the same bytes), are
    told apart in the order of `paths`: the first keeps its name, the next
    get ``-2``, ``-3``, ... (the first number not taken). The result depends
    only on `paths` and `folder`, so every worker and every rerun agrees.
    """
    stem_limit = MAX_NAME_BYTES - len(".json")
    taken = set()
    names = []
    for p in paths:
        p = Path(p)
        try:
            rel = p.relative_to(folder)
        except ValueError:
            rel = Path(p.name)
        dirs = [_component(d, MAX_NAME_BYTES) for d in rel.parent.parts]
        stem = _component(rel.stem, stem_limit)
        name = str(PurePosixPath(*dirs, stem))
        n = 2
        while name.casefold() in taken:
            suffix = f"-{n}"
            cut = _component(rel.stem, stem_limit - len(suffix))
            name = str(PurePosixPath(*dirs, cut + suffix))
            n += 1
        taken.add(name.casefold())
        names.append(name)
    return names


def _row(path, result, out_dir, model, sensor=None):
    """The table row of one sensor's result (a Calibration or an error),
    writing its calibration file ``<out_dir>/<sensor>.json``."""
    sensor = Path(path).stem if sensor is None else sensor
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
        out.parent.mkdir(parents=True, exist_ok=True)
        result.save(out)
    except (fluxcal.Error, OSError) as e:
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


def calibrate_file(path, out_dir, model="poly3", sensor=None, **options):
    """Fit one sensor's CSV file and write its calibration file.

    `path` is the CSV (columns x, y, z, f by default; `cols=`, `ref_col=`,
    `field=`, `skip_lines=`, `skip_bad=` and the fit options as for
    `fluxcal.fit_many`), the sensor's name is `sensor` (by default the file
    name without extension; `calibrate_folder` passes `output_names`'), and
    the calibration goes to ``<out_dir>/<sensor>.json``.
    Returns a dict with the keys of `COLUMNS`; on failure "error" holds the
    exception's class and message and the figures are NaN.
    """
    # fit_many returns the error instead of raising it: one code path.
    result = fluxcal.fit_many([os.fspath(path)], model=model, **options)[0]
    return _row(path, result, out_dir, model, sensor)


def calibrate_folder(folder, out_dir, client=None, model="poly3", pattern="*.csv", **options):
    """Calibrate every ``folder/<pattern>`` file into a pandas DataFrame.

    One row per sensor (columns `COLUMNS`, in the order of the sorted
    paths) and one calibration file per fitted sensor in `out_dir` (created
    if missing), at ``<out_dir>/<sensor>.json`` with the sensor names of
    `output_names` (with ``pattern="**/*.csv"``, ``a/s.csv`` and ``b/s.csv``
    are sensors ``a/s`` and ``b/s``), all decided before any file is
    written.
    With a `dask.distributed.Client`, each file is one task on the cluster;
    without one, all files are fitted in this process by `fluxcal.fit_many`'s
    threads. Other keyword arguments go to `fluxcal.fit_many` (folds, seed,
    robust, field, cols, ...).
    """
    import pandas as pd

    paths = sorted(str(p) for p in Path(folder).glob(pattern))
    sensors = output_names(paths, folder)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    if client is None:
        results = fluxcal.fit_many(paths, model=model, **options)
        rows = [_row(p, r, out_dir, model, s) for p, r, s in zip(paths, results, sensors)]
    else:
        # pure=False: a file may change between two calls with the same name.
        # client.map maps its positional iterables; keywords go to all.
        n = len(paths)
        futures = client.map(
            calibrate_file, paths, [str(out_dir)] * n, [model] * n, sensors,
            pure=False, **options
        )
        rows = client.gather(futures)
    return pd.DataFrame(rows, columns=COLUMNS)
