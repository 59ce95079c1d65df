"""Calibration files: Python and the CLI read what the other writes."""

import json
import pickle

import pytest

import fluxcal


def test_cli_file_loads_and_saves_byte_identical(sim_files, cli, tmp_path):
    cli_file = tmp_path / "cli.json"
    want = cli("fit", sim_files["sym"], "--model", "poly3", "-o", cli_file, "--json", json_out=True)
    cal = fluxcal.load(cli_file)
    assert cal.model == "poly3" and cal.units == "nT"
    assert cal.params == want["params"] and cal.uncertainty == want["uncertainty"]
    assert cal.coverage == want["coverage"] and cal.cv == want["cv"]
    assert cal.report["rms_after"] == want["rms_after"]
    again = tmp_path / "again.json"
    cal.save(again)
    assert again.read_bytes() == cli_file.read_bytes()
    assert cal.to_json() == cli_file.read_text()
    assert fluxcal.from_json(cal.to_json()).params == cal.params


def test_python_file_is_read_by_the_cli(sim_files, cli, tmp_path):
    m, f = fluxcal.read_csv(sim_files["other"])
    cal = fluxcal.fit(m, f, model="poly3", units="nT")
    path = tmp_path / "py.json"
    cal.save(path)
    text = json.loads(path.read_text())
    assert text["format"] == "fluxcal-calibration" and text["params"] == cal.params
    got = cli("eval", path, sim_files["rnd"], "--json", json_out=True)
    assert got["model"] == "poly3"
    assert got["rms_after"] == cal.eval(*fluxcal.read_csv(sim_files["rnd"]))["rms_after"]
    # `simulate --params` takes it too (the CLI parsed every field).
    cli("simulate", "--params", path, "-o", tmp_path / "back.csv")
    assert fluxcal.load(path).to_json() == path.read_text()


def test_pickle_keeps_everything(sim_files):
    cal = fluxcal.fit(*fluxcal.read_csv(sim_files["rnd"]), model="linear")
    back = pickle.loads(pickle.dumps(cal))
    assert back.report == cal.report and back.to_json() == cal.to_json()


def test_bad_files(sim_files, tmp_path):
    with pytest.raises(fluxcal.FileError, match="nope.json"):
        fluxcal.load(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "fluxcal-calibration", "version": 99}')
    with pytest.raises(fluxcal.CalibrationFileError, match="version 99 is not supported"):
        fluxcal.load(bad)
    bad.write_text('{"format": "fluxcal-calibration", "version": 1, "model": "linear",')
    with pytest.raises(fluxcal.CalibrationFileError, match="truncated"):
        fluxcal.load(bad)
    cal = fluxcal.fit(*fluxcal.read_csv(sim_files["sym"]))
    with pytest.raises(fluxcal.FileError):
        cal.save(tmp_path / "no" / "such" / "dir.json")
