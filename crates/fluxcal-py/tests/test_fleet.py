"""`fluxcal.fleet` without a cluster: no two sensors of one run share a
calibration file, whatever their paths."""

import json

import pytest

import fluxcal
from fluxcal.fleet import MAX_NAME_BYTES, calibrate_folder, output_names


def test_sensors_in_subfolders_with_one_file_name_keep_their_own_fits(tmp_path, cli):
    # The data loss of issue 30: a/s.csv (2000 rows) and b/s.csv (36 rows)
    # both wrote cal/s.json, which ended with the 36-row fit alone.
    fleet = tmp_path / "fleet"
    (fleet / "a").mkdir(parents=True)
    (fleet / "b").mkdir()
    cli("simulate", "--strategy", "random", "-n", 2000, "--seed", 3, "-o", fleet / "a" / "s.csv")
    cli("simulate", "--seed", 4, "-o", fleet / "b" / "s.csv")
    out = tmp_path / "cal"
    table = calibrate_folder(fleet, out, pattern="**/*.csv", model="linear")
    assert list(table.sensor) == ["a/s", "b/s"]
    assert table.error.isna().all(), list(table.error)
    assert list(table.n) == [2000, 36]
    assert list(table.calibration) == [str(out / "a" / "s.json"), str(out / "b" / "s.json")]
    for row in table.itertuples():
        assert json.loads(open(row.calibration).read())["fit"]["n"] == row.n
        assert fluxcal.load(row.calibration).report["n"] == row.n
    assert not (out / "s.json").exists()


def test_names_that_clash_are_numbered_and_bounded(tmp_path, cli):
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    long = "x" * 200
    names = ["s.csv", "S.csv", "s.txt", f"{long}.csv", f"{long}y.csv", "t\x07.csv"]
    for i, name in enumerate(names):
        cli("simulate", "--seed", 10 + i, "-o", fleet / name)
    out = tmp_path / "cal"
    table = calibrate_folder(fleet, out, pattern="*.*", model="linear")
    assert table.error.isna().all(), list(table.error)
    by_sensor = dict(zip(table.sensor, table.calibration))
    # Sorted paths: S.csv first, then s.csv, s.txt; the case-insensitive
    # clashes numbered in that order.
    assert list(table.sensor)[:3] == ["S", "s-2", "s-3"]
    cut = "x" * (MAX_NAME_BYTES - len(".json"))
    assert by_sensor[cut].endswith(cut + ".json")
    second = cut[: -len("-2")] + "-2"
    assert second in by_sensor
    assert "t_" in by_sensor
    files = sorted(p.name for p in out.iterdir())
    assert len(files) == len(names) == len({f.casefold() for f in files})
    assert all(len(f.encode()) <= MAX_NAME_BYTES for f in files)
    # Every row's file holds its own sensor's fit (different seeds).
    rms = {fluxcal.load(c).report["rms_after"] for c in table.calibration}
    assert len(rms) == len(names)


@pytest.mark.parametrize(
    "paths, want",
    [
        (["f/a/s.csv", "f/b/s.csv"], ["a/s", "b/s"]),
        (["f/s.csv", "f/S.CSV", "f/s-2.csv"], ["s", "S-2", "s-2-2"]),
        (["f/é.csv", "f/\u0000\u001b.csv", "g/z.csv"], ["é", "__", "z"]),
    ],
)
def test_output_names_are_decided_from_the_paths_alone(paths, want):
    assert output_names(paths, "f") == want
    # The same on every call: workers and reruns agree.
    assert output_names(paths, "f") == want
