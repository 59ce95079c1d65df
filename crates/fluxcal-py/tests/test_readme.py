"""The manual's Python example (docs/python-and-fleets.md, where the
README's Python text moved) runs and prints what the page shows."""

import contextlib
import io
import os
import re
from pathlib import Path

PAGE = Path(__file__).resolve().parents[3] / "docs" / "python-and-fleets.md"


def python_section():
    """The page up to its Fleets section: the example and the text that
    quotes its figures."""
    text = PAGE.read_text()
    return text[:text.index("\n## Fleets\n")]


def test_readme_example_reproduces(cli, tmp_path):
    section = python_section()
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    # The printed repr, as the page's comment lines show it.
    shown = re.search(r"print\(cal\)\n((?:# .*\n)+)", code).group(1)
    want = " ".join(line[2:].strip() for line in shown.splitlines())
    cli("simulate", "--strategy", "random", "-n", 2000, "--seed", 7, "-o", tmp_path / "rnd.csv")
    cli("simulate", "-o", tmp_path / "sym.csv")
    cli("simulate", "--strategy", "random", "-n", 20000, "--seed", 3, "--temp-range", "20,40",
        "-o", tmp_path / "warm.csv")
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(code, "docs/python-and-fleets.md", "exec"), {})
    finally:
        os.chdir(cwd)
    assert out.getvalue().strip() == want
    assert (tmp_path / "cal.json").exists()
    # The eval figures the page quotes (to the digits it shows).
    import fluxcal
    e = fluxcal.load(tmp_path / "cal.json").eval(*fluxcal.read_csv(tmp_path / "sym.csv"))
    assert f"'rms_before': {e['rms_before']:.3f}..." in section
    assert f"'rms_after': {e['rms_after']:.3f}..." in section
