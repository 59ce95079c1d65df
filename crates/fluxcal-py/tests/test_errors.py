"""Bad input raises a fluxcal exception with the library's message."""

import numpy as np
import pytest

import fluxcal


@pytest.fixture(scope="module")
def good(sim_files):
    return fluxcal.read_csv(sim_files["rnd"])


def test_classes():
    assert issubclass(fluxcal.Error, ValueError)
    for c in [fluxcal.InputError, fluxcal.CoverageError, fluxcal.FitError,
              fluxcal.CalibrationFileError, fluxcal.FileError]:
        assert issubclass(c, fluxcal.Error) and c is not fluxcal.Error
    assert issubclass(fluxcal.TooFewSamplesError, fluxcal.InputError)
    assert fluxcal.Error.__module__ == "fluxcal"


def test_non_finite(good):
    m, f = good
    bad = m.copy()
    bad[17, 2] = np.nan
    with pytest.raises(fluxcal.InputError, match="reading 17 is not finite"):
        fluxcal.fit(bad, f)
    bad = m.copy()
    bad[3, 0] = np.inf
    with pytest.raises(fluxcal.InputError, match="reading 3 is not finite"):
        fluxcal.fit(bad, f)
    g = f.copy()
    g[9] = -1.0
    with pytest.raises(fluxcal.InputError, match="reference value 9 is -1"):
        fluxcal.fit(m, g)
    g[9] = np.nan
    with pytest.raises(fluxcal.InputError, match="reference value 9"):
        fluxcal.fit(m, g)


def test_out_of_range(good):
    m, f = good
    with pytest.raises(fluxcal.InputError, match="express the data in another unit"):
        fluxcal.fit(m * 1e60, f)


def test_too_few_samples(good):
    m, f = good
    with pytest.raises(fluxcal.TooFewSamplesError, match="12 samples are fewer than the 18 parameters of model 'poly3'"):
        fluxcal.fit(m[:12], f[:12], model="poly3")


def test_planar_coverage():
    # A sensor turned about its z axis only: every direction in one plane.
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    m = np.column_stack([40000 * np.cos(t) + 300, 40000 * np.sin(t) - 200, np.full_like(t, 500.0)])
    f = np.full(len(t), np.hypot(40000, 500))
    with pytest.raises(fluxcal.CoverageError, match="lie within 0.0° of one plane") as e:
        fluxcal.fit(m, f)
    assert "rotate the sensor about a second axis" in str(e.value)


def test_shapes(good):
    m, f = good
    for shape_bad, shown in [(m[:, :2], r"\(2000, 2\)"), (m.ravel(), r"\(6000,\)"),
                             (m.reshape(1000, 2, 3), r"\(1000, 2, 3\)"), (m.T, r"\(3, 2000\)")]:
        with pytest.raises(fluxcal.InputError, match=r"m must have shape \(N, 3\).*" + shown):
            fluxcal.fit(shape_bad, f)
    with pytest.raises(fluxcal.InputError, match=r"f must have shape \(2000,\).*\(1999,\)"):
        fluxcal.fit(m, f[:-1])
    with pytest.raises(fluxcal.InputError, match=r"f must have shape \(2000,\).*\(2000, 1\)"):
        fluxcal.fit(m, f[:, None])


def test_dtypes(good):
    m, f = good
    with pytest.raises(fluxcal.InputError, match="m has dtype bool.*float64 or float32"):
        fluxcal.fit(m > 0, f)
    with pytest.raises(fluxcal.InputError, match="f has dtype complex128"):
        fluxcal.fit(m, f.astype(np.complex128))
    with pytest.raises(fluxcal.InputError, match="m must be an array of numbers"):
        fluxcal.fit([["a", "b", "c"]] * 20, field=1.0)
    with pytest.raises(fluxcal.InputError, match="m has dtype object"):
        fluxcal.fit(m.astype(object), f)
    with pytest.raises(fluxcal.InputError, match="m has dtype <U"):
        fluxcal.fit(m.astype(str), f)
    # Integer readings (raw counts) are numbers: converted exactly.
    counts = np.round(m).astype(np.int32)
    assert fluxcal.fit(counts, f).params == fluxcal.fit(counts.astype(np.float64), f).params


def test_options(good):
    m, f = good
    with pytest.raises(fluxcal.InputError, match="polynomial order 9 is above the highest supported order 3"):
        fluxcal.fit(m, f, model="poly9")
    with pytest.raises(fluxcal.InputError, match="robust: unknown method 'tukey'"):
        fluxcal.fit(m, f, robust="tukey")
    with pytest.raises(fluxcal.InputError, match="unknown unit 'furlong'"):
        fluxcal.fit(m, f, units="furlong")
    with pytest.raises(fluxcal.InputError, match="not both"):
        fluxcal.fit(m, f, field=49000.0)
    with pytest.raises(fluxcal.InputError, match="no reference"):
        fluxcal.fit(m)
    with pytest.raises(fluxcal.InputError, match="reject"):
        fluxcal.fit(m, f, reject_sigma=-1.0)


def test_dataframe_columns(good):
    pd = pytest.importorskip("pandas")
    m, f = good
    df = pd.DataFrame({"x": m[:, 0], "y": m[:, 1], "z": m[:, 2], "F": f})
    with pytest.raises(fluxcal.InputError, match="column 'f': no such column; the columns are: x, y, z, F"):
        fluxcal.fit(df)


def test_csv_errors(tmp_path):
    p = tmp_path / "in.csv"
    p.write_text("x,y,z,f\n1,2,3,4\n1,abc,3,4\n")
    with pytest.raises(fluxcal.InputError, match=r"in.csv:3: column 'y': 'abc' is not a number"):
        fluxcal.read_csv(p)
    with pytest.raises(fluxcal.FileError, match="missing.csv"):
        fluxcal.read_csv(tmp_path / "missing.csv")


def test_eval_and_apply_errors(good):
    m, f = good
    cal = fluxcal.fit(m, f)
    with pytest.raises(fluxcal.InputError, match=r"m must have shape \(N, 3\)"):
        cal.apply(m[:, :2])
    with pytest.raises(fluxcal.InputError, match=r"f must have shape"):
        cal.eval(m, f[:5])
    bad = m.copy()
    bad[0, 0] = np.nan
    with pytest.raises(fluxcal.InputError, match="not finite"):
        cal.eval(bad, f)
    assert np.isnan(cal.apply(bad)[0]).all() and np.isfinite(cal.apply(bad)[1:]).all()
