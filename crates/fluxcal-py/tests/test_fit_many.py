"""fit_many: one result or error per input, in order; same numbers as fit."""

import threading
import time

import numpy as np

import fluxcal


def test_mixed_inputs(sim_files, tmp_path):
    m, f = fluxcal.read_csv(sim_files["rnd"])
    planar = np.column_stack([np.cos(np.arange(50.0)), np.sin(np.arange(50.0)), np.zeros(50)])
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("x,y,z,f\n1,2,3\n")
    inputs = [
        str(sim_files["rnd"]),
        tmp_path / "missing.csv",
        (m, f),
        planar,  # with field=1: planar coverage
        sim_files["other"],
        bad_csv,
        (m[:10], f[:10]),
        "not-a-tuple-but-a-path-that-does-not-exist.csv",
        (m,),
    ]
    got = fluxcal.fit_many(inputs, model="poly3", field=None)
    assert len(got) == len(inputs)
    assert isinstance(got[0], fluxcal.Calibration)
    assert isinstance(got[1], fluxcal.FileError) and "missing.csv" in str(got[1])
    assert isinstance(got[2], fluxcal.Calibration)
    assert isinstance(got[3], fluxcal.InputError) and "no reference" in str(got[3])
    assert isinstance(got[4], fluxcal.Calibration)
    assert isinstance(got[5], fluxcal.InputError) and "bad.csv:2" in str(got[5])
    assert isinstance(got[6], fluxcal.TooFewSamplesError)
    assert isinstance(got[7], fluxcal.FileError)
    assert isinstance(got[8], fluxcal.InputError) and "pair (m, f)" in str(got[8])
    # The same numbers as one fit at a time, file or arrays.
    one = fluxcal.fit(m, f, model="poly3")
    assert got[0].params == one.params == got[2].params
    assert got[0].report["n"] == 2000 and got[0].report["rms_after"] == one.report["rms_after"]
    other = fluxcal.fit(*fluxcal.read_csv(sim_files["other"]), model="poly3")
    assert got[4].report["params"] == other.report["params"]
    planar_fit = fluxcal.fit_many([planar], field=1.0, model="linear")
    assert isinstance(planar_fit[0], fluxcal.CoverageError)


def test_many_arrays_in_parallel(sim_files):
    m, f = fluxcal.read_csv(sim_files["other"])
    rng = np.random.default_rng(1)
    sets = [(m + rng.normal(0, 5, m.shape), f) for _ in range(12)]
    got = fluxcal.fit_many(sets, model="poly2")
    for (mi, fi), g in zip(sets, got):
        assert g.params == fluxcal.fit(mi, fi, model="poly2").params


def test_fit_releases_the_gil(sim_files):
    # A fit on another thread must leave this thread running: while it
    # holds the GIL this loop would stall for the whole fit.
    m, f = fluxcal.read_csv(sim_files["other"])
    big_m = np.tile(m, (600, 1))  # 1 800 000 samples
    big_f = np.tile(f, 600)
    spans = {}

    def work():
        spans["start"] = time.perf_counter()
        fluxcal.fit(big_m, big_f, model="poly3", folds=5)
        spans["end"] = time.perf_counter()

    t = threading.Thread(target=work)
    ticks = []
    t.start()
    while t.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    t.join()
    during = [x for x in ticks if spans["start"] < x < spans["end"]]
    duration = spans["end"] - spans["start"]
    gaps = np.diff(during) if len(during) > 1 else [duration]
    assert duration > 0.2, "the fit is long enough to see a stall"
    assert max(gaps) < duration / 3, (max(gaps), duration)
