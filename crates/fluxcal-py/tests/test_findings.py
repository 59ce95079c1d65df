"""The CLI's warnings and refusals, case by case, through the Python package:
the library words each once, and both front ends show it (the CLI as
`fluxcal: warning: ...` with its flags, Python as a FluxcalWarning or a
fluxcal.Error with its keyword arguments)."""

import re
import warnings

import numpy as np
import pytest

import fluxcal

F = 49_000.0


def directions(n, seed, cap=False):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    if cap:
        v[:, 2] = np.abs(v[:, 2])  # one hemisphere only
    return v


def sensor(b, t=None):
    """Raw readings of a sensor with offsets, unequal scales and a
    temperature drift of its x offset (5 nT/K about 30 degC)."""
    m = b * np.array([1.02, 0.98, 1.01]) + np.array([120.0, -80.0, 40.0])
    if t is not None:
        m[:, 0] += 5.0 * (t - 30.0)
    return np.ascontiguousarray(m)


def write_csv(path, m, f, t=None):
    cols = [m[:, 0], m[:, 1], m[:, 2], f] + ([t] if t is not None else [])
    header = "x,y,z,f" + (",T" if t is not None else "")
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.17g")


def cli_warnings(p):
    return [line[len("fluxcal: warning: "):] for line in p.stderr.splitlines()
            if line.startswith("fluxcal: warning: ")]


def py_warnings(call):
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        result = call()
    return [str(w.message) for w in got if issubclass(w.category, fluxcal.FluxcalWarning)], result


def cli_error(p):
    assert p.returncode != 0, p.stdout
    return p.stderr.strip().removeprefix("fluxcal: error: ")


def test_extrapolated_directions_are_warned_of_alike(tmp_path, cli):
    b_cap = directions(600, 1, cap=True) * F
    b_all = directions(400, 2) * F
    f_cap, f_all = np.full(len(b_cap), F), np.full(len(b_all), F)
    cap, full, cal = tmp_path / "cap.csv", tmp_path / "full.csv", tmp_path / "cal.json"
    write_csv(cap, sensor(b_cap), f_cap)
    write_csv(full, sensor(b_all), f_all)
    cli("fit", cap, "--model", "linear", "--force", "-o", cal)
    want = [w.replace(f"of {full} ", "of the samples ")
            for w in cli_warnings(cli("eval", cal, full))]
    assert any("point in directions the fit never saw" in w for w in want), want
    got, e = py_warnings(lambda: fluxcal.load(cal).eval(sensor(b_all), f_all))
    assert got == want
    assert e["outside_directions"] > 0
    # apply warns of the same samples.
    got, _ = py_warnings(lambda: fluxcal.load(cal).apply(sensor(b_all)))
    assert got == want


def test_clamped_temperatures_are_warned_of_and_refused_alike(tmp_path, cli):
    b = directions(1500, 3) * F
    t = np.linspace(20.0, 40.0, len(b))
    m, f = sensor(b, t), np.full(len(b), F)
    cal_path = tmp_path / "warm.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fluxcal.fit(m, f, model="linear", temperature=t).save(cal_path)
    hot_t = np.linspace(30.0, 50.0, len(b))
    hot = tmp_path / "hot.csv"
    write_csv(hot, sensor(b, hot_t), f, hot_t)
    cal = fluxcal.load(cal_path)
    # Clamped by default: one warning, in each front end's words.
    # (The Python fit stored its array under the column name "temperature";
    # the CLI reads the file's column T.)
    want = [w.replace("column 'T'", "column 'temperature'")
            for w in cli_warnings(cli("eval", cal_path, hot, "--temp-col", "T"))]
    assert len(want) == 1 and "clamped to the range (--outside clamp)" in want[0], want
    got, _ = py_warnings(lambda: cal.eval(sensor(b, hot_t), f, temperature=hot_t))
    assert got == [want[0].replace("(--outside clamp)", '(outside="clamp")')]
    got, _ = py_warnings(lambda: cal.apply(sensor(b, hot_t), temperature=hot_t))
    assert got == [want[0].replace("(--outside clamp)", '(outside="clamp")')]
    # Refused under outside="error", naming where.
    p = cli("eval", cal_path, hot, "--temp-col", "T", "--outside", "error", check=False)
    cli_msg = cli_error(p).replace("column 'T'", "column 'temperature'")
    with pytest.raises(fluxcal.InputError) as e:
        cal.eval(sensor(b, hot_t), f, temperature=hot_t, outside="error")
    first = int(np.argmax(hot_t > 40.0))
    assert str(e.value) == (cli_msg.replace(f"{hot}: line {first + 2}", f"sample {first}")
                            .replace("(--outside error;", '(outside="error";'))
    # A non-finite temperature is refused, naming the column and sample.
    bad = hot_t.copy()
    bad[5] = np.nan
    with pytest.raises(fluxcal.InputError, match=r"'temperature' is NaN at sample 5"):
        cal.eval(sensor(b, hot_t), f, temperature=bad)
    with pytest.raises(fluxcal.InputError, match=r"'temperature' is NaN at sample 5"):
        cal.apply(sensor(b, hot_t), temperature=bad)


def test_an_implausible_unit_is_warned_of_alike(tmp_path, cli):
    b = directions(800, 4) * F
    m, f = sensor(b), np.full(len(b), F)
    path = tmp_path / "nt.csv"
    write_csv(path, m, f)
    want = cli_warnings(cli("fit", path, "--units", "uT"))
    assert want, "the CLI warns of nT readings declared as uT"
    got, _ = py_warnings(lambda: fluxcal.fit(m, f, units="uT"))
    assert got == [re.sub(r"--(\w+)", r"\1", w) for w in want]


@pytest.mark.parametrize("flags,kwargs", [
    (["--folds", "0", "--seed", "3"], {"folds": 0, "seed": 3}),
    (["--folds", "0", "--cv-shuffle"], {"folds": 0, "cv_shuffle": True}),
    (["--cv-blocks", "--seed", "1"], {"cv_blocks": True, "seed": 1}),
    (["--reject-sigma", "-2"], {"reject_sigma": -2.0}),
])
def test_contradictory_options_are_refused_alike(tmp_path, cli, flags, kwargs):
    b = directions(300, 5) * F
    m, f = sensor(b), np.full(len(b), F)
    path = tmp_path / "d.csv"
    write_csv(path, m, f)
    p = cli("fit", path, *flags, check=False)
    assert p.returncode == 2, p.stderr
    want = cli_error(p)
    with pytest.raises(fluxcal.InputError) as e:
        fluxcal.fit(m, f, **kwargs)
    # The same sentence, with each front end's names for the options.
    py_words = str(e.value)
    cli_words = re.sub(r"--folds 0", "folds=0", want)
    cli_words = re.sub(r"--([a-z-]+)", lambda g: g.group(1).replace("-", "_"), cli_words)
    assert py_words == cli_words


def test_field_and_a_vector_reference_are_refused_alike(tmp_path, cli):
    b = directions(300, 6) * F
    m = sensor(b)
    path = tmp_path / "v.csv"
    np.savetxt(path, np.column_stack([m, b]), delimiter=",", header="x,y,z,bx,by,bz",
               comments="", fmt="%.17g")
    p = cli("fit", path, "--ref-cols", "bx,by,bz", "--field", "49000", check=False)
    assert p.returncode == 2, p.stderr
    want = cli_error(p)
    with pytest.raises(fluxcal.InputError) as e:
        fluxcal.fit(m, field=F, ref_vector=b)
    assert str(e.value) == want.replace("--ref-cols", "ref_vector").replace("--field", "field")


def test_a_non_finite_covariate_is_refused_even_when_forced():
    b = directions(500, 7) * F
    t = np.linspace(20.0, 40.0, len(b))
    t[17] = np.nan
    with pytest.raises(fluxcal.InputError, match=r"temperature.*NaN"):
        fluxcal.fit(sensor(b), np.full(len(b), F), temperature=t, force=True)
