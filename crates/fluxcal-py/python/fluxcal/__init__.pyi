"""Type stubs of fluxcal (the extension module fluxcal._fluxcal)."""

import os
from typing import Any, Iterable, Literal, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "os.PathLike[str]"]
_Vectors = Union[npt.ArrayLike, Any]  # (N, 3) float64/float32 array, or a DataFrame

class Error(ValueError):
    """Base class of every fluxcal error; the message is the library's."""

class InputError(Error):
    """Bad input data or options (shape, dtype, NaN, lengths, range, option values, CSV rows)."""

class TooFewSamplesError(InputError):
    """Fewer samples than the model has parameters."""

class CoverageError(Error):
    """The orientations cannot determine the model; force=True fits anyway."""

class FitError(Error):
    """Not an ellipsoid, a numerical failure, or a failed cross-validation fold."""

class CalibrationFileError(Error):
    """A calibration file is not valid."""

class FileError(Error):
    """A file could not be opened, read or written."""

class FluxcalWarning(UserWarning):
    """What a fit, evaluation or application noticed (the CLI's warnings)."""

class Calibration:
    """A fitted or loaded calibration."""

    @property
    def model(self) -> str: ...
    @property
    def units(self) -> str: ...
    @property
    def params(self) -> dict[str, Any]:
        """Paper Table I layout: k (3 lists, k[i][n] in unit^-n), alpha_deg, beta_deg, gamma_deg, offset."""
    @property
    def uncertainty(self) -> Optional[dict[str, Any]]: ...
    @property
    def coverage(self) -> Optional[dict[str, Any]]: ...
    @property
    def cv(self) -> Optional[dict[str, Any]]: ...
    @property
    def report(self) -> Optional[dict[str, Any]]:
        """The fields of `fluxcal fit --json` (a loaded file: its "fit" section)."""
    @property
    def covariates(self) -> Optional[list[dict[str, Any]]]:
        """The drifts of a fit with temperature/time (the file's "covariates" block), or None."""
    def apply(
        self,
        m: _Vectors,
        *,
        temperature: Optional[npt.ArrayLike] = None,
        time: Optional[npt.ArrayLike] = None,
        outside: Literal["clamp", "extrapolate", "error"] = "clamp",
    ) -> npt.NDArray[np.float64]:
        """Calibrated (N, 3) vectors of raw (N, 3) readings (at each sample's temperature/time
        when the calibration has drifts)."""
    def magnitude(
        self,
        m: _Vectors,
        *,
        temperature: Optional[npt.ArrayLike] = None,
        time: Optional[npt.ArrayLike] = None,
        outside: Literal["clamp", "extrapolate", "error"] = "clamp",
    ) -> npt.NDArray[np.float64]:
        """|B| (N,) of raw (N, 3) readings."""
    def eval(
        self,
        m: _Vectors,
        f: Optional[npt.ArrayLike] = None,
        *,
        field: Optional[float] = None,
        temperature: Optional[npt.ArrayLike] = None,
        time: Optional[npt.ArrayLike] = None,
        outside: Literal["clamp", "extrapolate", "error"] = "clamp",
    ) -> dict[str, Any]:
        """{"n", "model", "units", "reference_units", "rms_before", "rms_after"}
        (paper eq. 8), and "outside_directions", "outside_field" (samples
        whose calibration is extrapolated) when the file records its fit's
        coverage; as ``fluxcal eval --json``."""
    def save(self, path: _Path) -> None: ...
    def to_json(self) -> str: ...

def fit(
    m: _Vectors,
    f: Optional[Union[npt.ArrayLike, str]] = None,
    *,
    field: Optional[float] = None,
    model: str = "linear",
    temperature: Optional[Union[npt.ArrayLike, str]] = None,
    time: Optional[Union[npt.ArrayLike, str]] = None,
    robust: Optional[Literal["huber"]] = None,
    reject_sigma: Optional[float] = None,
    folds: Optional[int] = None,
    cv_blocks: bool = False,
    cv_shuffle: bool = False,
    seed: Optional[int] = None,
    force: bool = False,
    warm_start: bool = True,
    units: str = "nT",
    cols: Optional[Tuple[str, str, str]] = None,
    ref_col: str = "f",
    temp_order: int = 1,
    temp_terms: str = "offset,scale",
    temp_unit: str = "K",
    time_order: int = 1,
    time_terms: str = "offset,scale",
    time_unit: str = "s",
) -> Calibration:
    """Fit a calibration to raw readings m (N, 3) and the true magnitude f (N,) or field."""

def fit_many(
    inputs: Iterable[Union[_Path, Tuple[npt.ArrayLike, npt.ArrayLike], _Vectors]],
    *,
    field: Optional[float] = None,
    model: str = "linear",
    robust: Optional[Literal["huber"]] = None,
    reject_sigma: Optional[float] = None,
    folds: Optional[int] = None,
    cv_blocks: bool = False,
    cv_shuffle: bool = False,
    seed: Optional[int] = None,
    force: bool = False,
    warm_start: bool = True,
    units: str = "nT",
    cols: Optional[Tuple[str, str, str]] = None,
    ref_col: str = "f",
    skip_lines: int = 0,
    skip_bad: bool = False,
) -> list[Union[Calibration, Error]]:
    """Fit many sensors in parallel: a Calibration or the (unraised) error per input, in order."""

def read_csv(
    path: _Path,
    *,
    cols: Optional[Tuple[str, str, str]] = None,
    ref_col: str = "f",
    field: Optional[float] = None,
    skip_lines: int = 0,
    skip_bad: bool = False,
) -> Tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(m, f) of a CSV file, read by fluxcal's own reader."""

def load(path: _Path) -> Calibration:
    """Read a calibration file (`fluxcal fit -o`, `Calibration.save`)."""

def from_json(text: str) -> Calibration:
    """A calibration from a calibration file's text."""
