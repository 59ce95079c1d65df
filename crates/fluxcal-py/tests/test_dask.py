"""The fleet recipe on a Dask LocalCluster of 2 workers."""

import math

import pytest

import fluxcal
from fluxcal.fleet import COLUMNS, calibrate_folder

distributed = pytest.importorskip("dask.distributed")

import fleet  # noqa: E402  (examples/fleet.py, put on sys.path by conftest)


def test_fleet_on_local_cluster(tmp_path, cli):
    folder = tmp_path / "csv"
    paths = fleet.simulate_fleet(folder, 6, samples=1500)
    # Two sensors that must fail, each with its reason in the table.
    (folder / "sensor_bad.csv").write_text("x,y,z,f\n1,2,3,4\n1,2,oops,4\n")
    (folder / "sensor_few.csv").write_text(
        "x,y,z,f\n" + "".join(f"{1000 + i},{-2000 + 3 * i},{i * i},49000\n" for i in range(10)))
    out = tmp_path / "cal"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        table = calibrate_folder(folder, out, client=client, model="poly3")
    assert list(table.columns) == COLUMNS
    assert list(table.sensor) == sorted(p.stem for p in paths) + ["sensor_bad", "sensor_few"]
    ok = table[table.error.isna()]
    assert len(ok) == 6
    assert (ok.rms_after < ok.rms_before / 5).all() and ok.converged.all()
    # Not refused; poly3 on 1500 samples of random rotation may be flagged
    # as extrapolated (marginal).
    assert set(ok.coverage) <= {"good", "marginal"}
    assert all(not math.isnan(x) for x in ok.cv_rms)
    bad = table.set_index("sensor")
    assert bad.loc["sensor_bad", "error"].startswith("InputError: ") and "sensor_bad.csv:3" in bad.loc["sensor_bad", "error"]
    assert bad.loc["sensor_few", "error"].startswith("TooFewSamplesError: ")
    assert math.isnan(bad.loc["sensor_bad", "rms_after"])
    # One calibration file per fitted sensor, which the CLI reads, with the
    # numbers of a local fit of the same file.
    local = calibrate_folder(folder, tmp_path / "local", model="poly3")
    for row, lrow in zip(ok.itertuples(), local[local.error.isna()].itertuples()):
        assert (row.sensor, row.rms_after, row.cv_rms) == (lrow.sensor, lrow.rms_after, lrow.cv_rms)
        ev = cli("eval", row.calibration, folder / f"{row.sensor}.csv", "--json", json_out=True)
        assert ev["rms_after"] == pytest.approx(row.rms_after, rel=1e-9)
        assert fluxcal.load(row.calibration).to_json() == (tmp_path / "local" / f"{row.sensor}.json").read_text()
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{s}.json" for s in ok.sensor)
