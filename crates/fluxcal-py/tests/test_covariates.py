"""Temperature drifts and the CV split from Python: the same numbers as
`fluxcal fit --temp-col` / `--cv-shuffle` on the file, and apply/eval at
each sample's temperature as `fluxcal apply` does."""

import numpy as np
import pandas as pd
import pytest

import fluxcal

SAME = ["n", "n_fitted", "model", "n_params", "rms_before", "rms_after", "cv_rms", "cv",
        "iterations", "termination", "converged", "params", "uncertainty", "coverage",
        "selection", "stages", "skipped_rows"]


@pytest.fixture(scope="module")
def warm_file(tmp_path_factory, cli):
    """A random run of the simulated MAG3300 while the ambient ramps 20 -> 40 °C."""
    path = tmp_path_factory.mktemp("warm") / "warm.csv"
    cli("simulate", "--strategy", "random", "-n", 6000, "--seed", 9, "--temp-range", "20,40",
        "-o", path)
    return path


def columns(path):
    d = np.genfromtxt(path, delimiter=",", names=True)
    m = np.ascontiguousarray(np.column_stack([d["x"], d["y"], d["z"]]))
    return m, np.ascontiguousarray(d["f"]), np.ascontiguousarray(d["T"])


def test_temperature_fit_matches_cli_and_recovers_the_drift(warm_file, cli, tmp_path):
    want = cli("fit", warm_file, "--model", "poly3", "--temp-col", "T", "--temp-unit", "degC",
               "--json", json_out=True)
    m, f, t = columns(warm_file)
    frame = pd.DataFrame({"x": m[:, 0], "y": m[:, 1], "z": m[:, 2], "f": f, "T": t})
    cal = fluxcal.fit(frame, model="poly3", temperature="T", temp_unit="degC")
    got = cal.report
    for key in SAME:
        assert got[key] == want[key], key
    # Every key the CLI prints, "covariates" included (output: the CLI's -o).
    assert set(got) == set(want), set(got) ^ set(want)
    assert got["covariates"] == want["covariates"]
    cov = cal.covariates
    assert len(cov) == 1 and cov[0]["column"] == "T" and cov[0]["unit"] == "degC"
    # The simulated MAG3300's offset drift: 15, -12, 18 nT/K.
    d = [row[0] for row in cov[0]["coefficients"]["offset"]]
    assert np.allclose(d, [15.0, -12.0, 18.0], atol=1.0), d
    # An array instead of a column: the same fit, stored as "temperature".
    arr = fluxcal.fit(m, f, model="poly3", temperature=t, temp_unit="degC")
    assert arr.params == cal.params
    assert arr.covariates[0]["column"] == "temperature"

    # apply at each sample's temperature = fluxcal apply on the file.
    path = tmp_path / "cal.json"
    cal.save(path)
    out = tmp_path / "applied.csv"
    cli("apply", path, warm_file, "-o", out)
    a = np.genfromtxt(out, delimiter=",", names=True)
    b = cal.apply(m, temperature=t)
    want_b = np.column_stack([a["x"], a["y"], a["z"]])
    assert np.max(np.abs(b - want_b) / a["b"][:, None]) < 1e-12
    assert np.allclose(cal.magnitude(m, temperature=t), np.linalg.norm(b, axis=1), rtol=1e-15)
    e = cal.eval(m, f, temperature=t)
    assert abs(e["rms_after"] - got["rms_after"]) < 1e-9 * got["rms_after"]
    # Without the temperature the drift calibration cannot be applied.
    with pytest.raises(fluxcal.InputError, match="temperature"):
        cal.apply(m)
    with pytest.raises(fluxcal.InputError, match="no time drift"):
        cal.apply(m, temperature=t, time=t)
    hot = t.copy()
    hot[3] = 200.0
    with pytest.raises(fluxcal.InputError, match="outside the fitted range"):
        cal.apply(m, temperature=hot, outside="error")
    # Clamped by default; extrapolated when asked.
    clamped, extra = cal.apply(m, temperature=hot), cal.apply(m, temperature=hot,
                                                              outside="extrapolate")
    assert not np.array_equal(clamped[3], extra[3])
    assert np.array_equal(clamped[4], extra[4])
    # A static calibration refuses a temperature.
    static = fluxcal.fit(m, f, model="poly3")
    with pytest.raises(fluxcal.InputError, match="no temperature drift"):
        static.apply(m, temperature=t)


def test_cv_shuffle_matches_cli(sim_files, cli):
    path = sim_files["rnd"]
    want = cli("fit", path, "--model", "linear", "--cv-shuffle", "--seed", "4", "--json",
               json_out=True)
    d = np.genfromtxt(path, delimiter=",", names=True)
    m = np.ascontiguousarray(np.column_stack([d["x"], d["y"], d["z"]]))
    got = fluxcal.fit(m, np.ascontiguousarray(d["f"]), model="linear", cv_shuffle=True, seed=4)
    assert got.report["cv"] == want["cv"]
    assert got.report["cv_rms"] == want["cv_rms"]
    with pytest.raises(fluxcal.InputError, match="not both"):
        fluxcal.fit(m, d["f"], cv_shuffle=True, cv_blocks=True)
    with pytest.raises(fluxcal.InputError, match="folds=0"):
        fluxcal.fit(m, d["f"], cv_shuffle=True, folds=0)


def test_fit_many_reads_covariate_and_reference_columns_of_files(warm_file, cli, tmp_path):
    # A fleet of logs with a temperature column: the covariate is read
    # beside the readings, and each result is `fluxcal fit --temp-col`.
    want = cli("fit", warm_file, "--model", "poly3", "--temp-col", "T", "--temp-unit", "degC",
               "--json", json_out=True)
    got = fluxcal.fit_many([warm_file, str(warm_file)], model="poly3", temperature="T",
                           temp_unit="degC")
    for cal in got:
        assert isinstance(cal, fluxcal.Calibration), cal
        for key in SAME:
            assert cal.report[key] == want[key], key
        assert cal.covariates[0]["column"] == "T" and cal.covariates[0]["unit"] == "degC"
    # A vector reference from three columns: `fluxcal fit --ref-cols`.
    coil = tmp_path / "coil.csv"
    cli("simulate", "--strategy", "coil", "--seed", 5, "-o", coil)
    ref = cli("fit", coil, "--ref-cols", "bx,by,bz", "--model", "linear", "--folds", "0",
              "--json", json_out=True)
    [vec] = fluxcal.fit_many([coil], model="linear", folds=0, ref_vector=("bx", "by", "bz"))
    assert vec.report["rms_vector_after"] == ref["rms_vector_after"]
    assert vec.report["alignment"] == ref["alignment"]
    # Missing columns fail that sensor only; arrays cannot name columns.
    m, f, t = columns(warm_file)
    bad = fluxcal.fit_many([coil, (m, f)], model="linear", temperature="temp")
    assert isinstance(bad[0], fluxcal.InputError) and "'temp'" in str(bad[0]), bad[0]
    assert isinstance(bad[1], fluxcal.InputError) and "columns of CSV files" in str(bad[1])
