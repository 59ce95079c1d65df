"""Shared fixtures: the CLI binary, simulated files, CLI runs."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "examples"))

import fleet  # noqa: E402  (examples/fleet.py: random sensors, simulated fleets)


@pytest.fixture(scope="session")
def cli():
    """Runs the `fluxcal` CLI; returns its stdout (JSON parsed when asked)."""
    exe = fleet.fluxcal_bin()

    def run(*args, json_out=False, check=True):
        p = subprocess.run([exe, *map(str, args)], capture_output=True, text=True)
        if check and p.returncode != 0:
            raise AssertionError(f"fluxcal {' '.join(map(str, args))} failed: {p.stderr}")
        return json.loads(p.stdout) if json_out else p
    return run


@pytest.fixture(scope="session")
def sim_files(tmp_path_factory, cli):
    """Simulated files: the paper's 36 positions, 2000 random samples, and a
    random sensor with 3000 samples."""
    d = tmp_path_factory.mktemp("sim")
    sym, rnd, other = d / "sym.csv", d / "rnd.csv", d / "other.csv"
    cli("simulate", "-o", sym, "--seed", 1)
    cli("simulate", "--strategy", "random", "-n", 2000, "--seed", 7, "-o", rnd)
    params = d / "p.json"
    params.write_text(json.dumps(fleet.random_sensor(5)))
    cli("simulate", "--strategy", "random", "-n", 3000, "--seed", 5, "--params", params, "-o", other)
    return {"sym": sym, "rnd": rnd, "other": other}
