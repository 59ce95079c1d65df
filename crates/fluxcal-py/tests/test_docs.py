"""The documents hold together: every `.md` file named anywhere in the
repository (code, comments, scripts, docs) exists, every relative link and
image in a Markdown file points at a file that exists (and, with an anchor,
at a heading of it), and the README stays short (issue 29: at most 400
lines). Needs no build: it reads the repository's text files."""

import re
import unicodedata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
# Build output, version control and the Python test environment.
SKIP_DIRS = {".git", "target", "node_modules", "__pycache__", ".pytest_cache"}
TEXT_SUFFIXES = {".rs", ".py", ".pyi", ".sh", ".md", ".toml", ".txt", ".yml", ".yaml", ".json", ".html"}
# Extensionless scripts that are text.
TEXT_NAMES = {"run"}
MD_NAME = re.compile(r"[A-Za-z0-9_./-]*[A-Za-z0-9_-]\.md\b")
URL = re.compile(r"[a-z]+://\S+")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def text_files():
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS for part in rel.parts) or not path.is_file():
            continue
        if path.suffix in TEXT_SUFFIXES or path.name in TEXT_NAMES:
            # Recorded data (large CSV/JSON under tests/data) is not prose.
            if path.stat().st_size <= 2_000_000:
                yield path


def inside(path):
    try:
        path.resolve().relative_to(ROOT)
        return True
    except ValueError:
        return False


def md_name_exists(name, where, basenames):
    """A bare name (`SOURCE.md`) must be some file's name in the repository;
    a path must exist relative to the naming file's folder or one of its
    parents (a crate's `../../README.md` is relative to the crate). A path
    into a sibling folder of the clone (`../shared/data/...`, where the team
    keeps the full recordings) names something outside the repository."""
    if "/" not in name:
        return name in basenames
    if re.match(r"\.\./[^./][^/]*/", name) and not inside(ROOT / name):
        return True
    bases = [where.parent, *where.parent.parents]
    return any(inside(b / name) and (b / name).is_file() for b in bases if inside(b))


def test_every_md_named_anywhere_exists():
    files = list(text_files())
    basenames = {p.name for p in files}
    missing = []
    for path in files:
        if path == Path(__file__).resolve():
            continue  # its own checks name missing files on purpose
        for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            line = URL.sub("", line)
            for name in MD_NAME.findall(line):
                if not md_name_exists(name, path, basenames):
                    missing.append(f"{path.relative_to(ROOT)}:{lineno}: {name}")
    assert not missing, "these .md files are named but not in the repository:\n" + "\n".join(missing)


def slug(heading):
    """GitHub's anchor for a heading: lower case, punctuation dropped
    (letters, digits, '-', '_' and spaces kept), spaces to hyphens."""
    text = unicodedata.normalize("NFC", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(md):
    out, fence = set(), False
    for line in md.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and line.startswith("#"):
            out.add(slug(line.lstrip("#")))
    return out


def test_relative_links_and_anchors_resolve():
    broken = []
    for md in (p for p in text_files() if p.suffix == ".md"):
        fence = False
        for lineno, line in enumerate(md.read_text().splitlines(), 1):
            if line.startswith("```"):
                fence = not fence
            if fence:
                continue
            for target in LINK.findall(line):
                if re.match(r"[a-z]+:", target):
                    continue
                file, _, anchor = target.partition("#")
                dest = (md.parent / file) if file else md
                where = f"{md.relative_to(ROOT)}:{lineno}: {target}"
                if not dest.is_file():
                    broken.append(f"{where}: no such file")
                elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                    broken.append(f"{where}: no heading with that anchor")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_the_checks_see_what_they_look_for():
    # Anchors as GitHub makes them, and names outside the repository.
    assert slug("Vector reference (`--ref-cols`)") == "vector-reference---ref-cols"
    assert slug("6. Covariates, coil facilities, vector reference and starts") == \
        "6-covariates-coil-facilities-vector-reference-and-starts"
    here = ROOT / "crates" / "fluxcal" / "tests" / "x.rs"
    assert md_name_exists("../../README.md", here, set())
    assert not md_name_exists("../../NOSUCH.md", here, set())
    assert not md_name_exists("NOSUCH.md", here, {"README.md"})
    assert md_name_exists("../shared/data/x/SOURCE.md", ROOT / "tests" / "data" / "x" / "SOURCE.md", set())
    assert MD_NAME.findall("see DESIGN.md §6 and docs/architecture.md §2") == \
        ["DESIGN.md", "docs/architecture.md"]


def test_readme_is_short():
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= 400, f"README.md has {lines} lines; the manual is docs/"
