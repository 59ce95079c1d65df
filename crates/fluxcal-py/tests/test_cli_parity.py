"""The Python fit of a file's arrays gives the CLI's numbers, bit for bit."""

import numpy as np
import pandas as pd
import pytest

import fluxcal

# Fields of `fit --json` that depend only on the samples and options (not
# on line numbers of a file, which arrays do not have).
SAME = ["n", "n_fitted", "model", "n_params", "rms_before", "rms_after", "cv_rms", "cv",
        "iterations", "termination", "converged", "params", "uncertainty", "coverage",
        "selection", "stages", "skipped_rows"]


def arrays(path):
    """The file's columns, parsed by numpy (not by fluxcal's reader)."""
    d = np.genfromtxt(path, delimiter=",", names=True)
    m = np.column_stack([d["x"], d["y"], d["z"]])
    return np.ascontiguousarray(m), np.ascontiguousarray(d["f"])


@pytest.mark.parametrize("name,model,extra", [
    ("sym", "linear", []),
    ("sym", "poly3", []),
    ("rnd", "poly3", []),
    ("rnd", "auto", []),
    ("other", "poly2", ["--folds", "7", "--seed", "3"]),
    ("rnd", "diag", ["--cv-blocks"]),
    ("rnd", "linear", ["--folds", "0"]),
])
def test_fit_matches_cli_json(sim_files, cli, name, model, extra):
    path = sim_files[name]
    want = cli("fit", path, "--model", model, "--json", *extra, json_out=True)
    m, f = arrays(path)
    kw = {}
    if "--folds" in extra:
        kw["folds"] = int(extra[extra.index("--folds") + 1])
    if "--seed" in extra:
        kw["seed"] = int(extra[extra.index("--seed") + 1])
    if "--cv-blocks" in extra:
        kw["cv_blocks"] = True
    got = fluxcal.fit(m, f, model=model, **kw).report
    assert set(got) == set(want), "the report has the fields of fit --json"
    for key in SAME:
        # Exact equality: same f64 bits (JSON round-trips every float exactly).
        assert got[key] == want[key], key
    assert got["output"] is None


def test_robust_matches_cli(sim_files, cli):
    path = sim_files["rnd"]
    want = cli("fit", path, "--model", "linear", "--robust", "huber", "--reject-sigma", "3",
               "--json", json_out=True)
    m, f = arrays(path)
    got = fluxcal.fit(m, f, model="linear", robust="huber", reject_sigma=3).report
    for key in ["params", "rms_after", "cv_rms", "uncertainty"]:
        assert got[key] == want[key], key
    r, w = got["robust"], want["robust"]
    assert r["scale"] == w["scale"] and r["fits"] == w["fits"]
    assert [x["index"] for x in r["rejected"]] == [x["index"] for x in w["rejected"]]
    assert len(w["rejected"]) > 0 and all("line" in x for x in w["rejected"])
    assert all(x.get("line") is None for x in r["rejected"])  # arrays have no lines


def test_read_csv_and_dataframe_give_the_same_fit(sim_files, cli):
    path = sim_files["other"]
    want = cli("fit", path, "--model", "poly3", "--json", json_out=True)
    m, f = fluxcal.read_csv(path)
    assert m.shape == (3000, 3) and m.dtype == np.float64 and f.shape == (3000,)
    assert fluxcal.fit(m, f, model="poly3").report["params"] == want["params"]
    df = pd.read_csv(path)
    assert fluxcal.fit(df, model="poly3").report["params"] == want["params"]
    renamed = df.rename(columns={"x": "mx", "y": "my", "z": "mz", "f": "F"})
    got = fluxcal.fit(renamed, model="poly3", cols=("mx", "my", "mz"), ref_col="F")
    assert got.report["params"] == want["params"]
    assert fluxcal.fit(renamed, "F", model="poly3", cols=("mx", "my", "mz")).params == want["params"]


def test_constant_field_matches_cli(sim_files, cli):
    path = sim_files["rnd"]
    want = cli("fit", path, "--model", "linear", "--field", "49000", "--json", json_out=True)
    m, _ = arrays(path)
    got = fluxcal.fit(m, field=49000.0, model="linear").report
    assert got["params"] == want["params"] and got["rms_after"] == want["rms_after"]


def test_layouts_and_dtypes_give_the_same_fit(sim_files):
    m, f = arrays(sim_files["rnd"])
    ref = fluxcal.fit(m, f, model="poly3").params
    assert fluxcal.fit(np.asfortranarray(m), f, model="poly3").params == ref
    assert fluxcal.fit(m.tolist(), f.tolist(), model="poly3").params == ref
    wide = np.zeros((len(m), 5))
    wide[:, 1:4] = m
    assert fluxcal.fit(wide[:, 1:4], f, model="poly3").params == ref  # strided view
    ro = m.copy()
    ro.setflags(write=False)
    assert fluxcal.fit(ro, f, model="poly3").params == ref
    m32 = m.astype(np.float32)
    assert fluxcal.fit(m32, f, model="poly3").params == \
        fluxcal.fit(m32.astype(np.float64), f, model="poly3").params
    assert fluxcal.fit(m[::2], f[::2], model="poly3").params == \
        fluxcal.fit(m[::2].copy(), f[::2].copy(), model="poly3").params


def test_apply_magnitude_eval(sim_files, cli, tmp_path):
    path = sim_files["rnd"]
    m, f = arrays(path)
    cal = fluxcal.fit(m, f, model="poly3")
    b = cal.apply(m)
    assert b.shape == (len(m), 3) and b.dtype == np.float64
    assert np.array_equal(cal.magnitude(m), np.sqrt((b * b).sum(axis=1)))
    e = cal.eval(m, f)
    assert e["rms_after"] == pytest.approx(cal.report["rms_after"], rel=1e-9)
    assert e["rms_before"] == cal.report["rms_before"]
    # The CLI's apply of the saved file gives the same vectors, to the bit.
    cal.save(tmp_path / "cal.json")
    cli("apply", tmp_path / "cal.json", path, "-o", tmp_path / "out.csv")
    out = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True)
    assert np.array_equal(np.column_stack([out["x"], out["y"], out["z"]]), b)
    assert np.array_equal(out["b"], cal.magnitude(m))
    # And its eval gives the same RMS.
    want = cli("eval", tmp_path / "cal.json", path, "--json", json_out=True)
    assert (want["rms_before"], want["rms_after"]) == (e["rms_before"], e["rms_after"])
    for key in ("n", "model", "units", "reference_units", "outside_directions", "outside_field"):
        assert e[key] == want[key], key
    # Half a sphere of directions: the other half is extrapolated, as the
    # CLI counts it.
    half = m[:, 2] > m[:, 2].mean()
    cal_half = fluxcal.fit(m[half], f[half], model="linear")
    cal_half.save(tmp_path / "half.json")
    e_half = cal_half.eval(m, f)
    want_half = cli("eval", tmp_path / "half.json", path, "--json", json_out=True)
    assert e_half["outside_directions"] == want_half["outside_directions"] > 0
    assert "poly3" in repr(cal) and "rms" in repr(cal)


def test_help_teaches():
    doc = fluxcal.fit.__doc__
    for word in ["(N, 3)", "poly3", "Table I", "field", "folds", "InputError", "CoverageError", "GIL"]:
        assert word in doc, word
    assert fluxcal.fit.__text_signature__.startswith("(m, f=None, *, field=None, model=\"linear\"")
