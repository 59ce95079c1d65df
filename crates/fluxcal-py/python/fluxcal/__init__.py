"""fluxcal: scalar calibration of three-axis magnetometers.

Implements Pang et al., "A New Calibration Method of Three Axis Magnetometer
With Nonlinearity Suppression", IEEE Trans. Magn. 49(9), 2013, in Rust.

    >>> import fluxcal
    >>> cal = fluxcal.fit(m, f, model="poly3")   # m: (N, 3) raw readings, f: (N,) true |B|
    >>> cal.report["rms_after"], cal.params["offset"]
    >>> b = cal.apply(m)                          # calibrated x, y, z
    >>> cal.save("cal.json")                      # the file `fluxcal fit -o` writes

`fit_many` fits many sensors in parallel; `fluxcal.fleet` calibrates a
folder of per-sensor CSV files on a Dask cluster.
"""

from ._fluxcal import (
    CalibrationFileError,
    Calibration,
    CoverageError,
    Error,
    FileError,
    FitError,
    FluxcalWarning,
    InputError,
    TooFewSamplesError,
    __version__,
    fit,
    fit_many,
    from_json,
    load,
    read_csv,
)

__all__ = [
    "Calibration",
    "CalibrationFileError",
    "CoverageError",
    "Error",
    "FileError",
    "FitError",
    "FluxcalWarning",
    "InputError",
    "TooFewSamplesError",
    "__version__",
    "fit",
    "fit_many",
    "from_json",
    "load",
    "read_csv",
]
