"""fit(..., ref_vector=...) is `fluxcal fit --ref-cols`: the same report
figures and alignment; apply returns components in the reference frame."""

import numpy as np
import pytest

import fluxcal


@pytest.fixture(scope="module")
def coil(tmp_path_factory, cli):
    d = tmp_path_factory.mktemp("coil")
    path = d / "coil.csv"
    cli("simulate", "--strategy", "coil", "--seed", 5, "-o", path)
    data = np.genfromtxt(path, delimiter=",", names=True)
    m = np.column_stack([data["x"], data["y"], data["z"]])
    b = np.column_stack([data["bx"], data["by"], data["bz"]])
    return path, m, b


def test_ref_vector_matches_the_cli(coil, cli):
    path, m, b = coil
    cal = fluxcal.fit(m, ref_vector=b, model="poly3", folds=0)
    ref = cli("fit", path, "--ref-cols", "bx,by,bz", "--model", "poly3",
              "--folds", "0", "--json", json_out=True)
    r = cal.report
    # The CSV holds 3 decimals, as the arrays read from it.
    assert r["rms_vector_after"] == pytest.approx(ref["rms_vector_after"], rel=1e-9)
    assert r["rms_vector_before"] == pytest.approx(ref["rms_vector_before"], rel=1e-12)
    assert r["alignment"]["angles_deg"] == pytest.approx(ref["alignment"]["angles_deg"], rel=1e-6)
    assert r["rms_vector_after"] < 1.9
    # apply: the reference frame, to the noise.
    out = cal.apply(m)
    rms = np.sqrt(((out - b) ** 2).sum() / (len(m) - 1))
    assert rms == pytest.approx(r["rms_vector_after"], rel=1e-6)


def test_ref_vector_errors(coil):
    _, m, b = coil
    with pytest.raises(fluxcal.InputError, match="ref_vector has 10 rows"):
        fluxcal.fit(m, ref_vector=b[:10])
    # A scalar fit's report has no vector keys.
    cal = fluxcal.fit(m, np.linalg.norm(b, axis=1), folds=0)
    assert "rms_vector_after" not in cal.report and "alignment" not in cal.report
