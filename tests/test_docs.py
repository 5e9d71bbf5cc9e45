"""The documentation covers every module, and nothing in the repository points outside it."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "nanosat_jax"


def nav_block() -> str:
    """The `nav:` section of mkdocs.yml (up to the next top-level key)."""
    text = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    match = re.search(r"^nav:\s*\n((?:[ \t]+.*\n|\s*\n)*)", text, flags=re.MULTILINE)
    assert match, "mkdocs.yml has no nav section"
    return match.group(1)


def nav_paths(prefix: str, suffix: str) -> list[str]:
    """Names of the nav entries `- title: prefix/NAME.suffix` (or `- prefix/NAME.suffix`)."""
    pattern = rf"^\s*-\s*(?:[^:\n]+:\s*)?{re.escape(prefix)}/([\w.]+){re.escape(suffix)}\s*$"
    return re.findall(pattern, nav_block(), flags=re.MULTILINE)


def public_modules() -> list[str]:
    """Public modules and subpackages, dotted below the package (``closed_form.roots``)."""
    names = [p.stem for p in PACKAGE.glob("*.py") if not p.name.startswith("_")]
    for pkg in PACKAGE.iterdir():
        if (pkg / "__init__.py").is_file() and not pkg.name.startswith("_"):
            names.append(pkg.name)
            names += [f"{pkg.name}.{p.stem}" for p in pkg.glob("*.py") if not p.name.startswith("_")]
    return sorted(names)


def test_nav_parser_reads_the_entries():
    # The parser must see the known pages, or the coverage tests below would pass vacuously.
    assert "index" in nav_paths("api", ".md")
    assert {"constants", "motion", "closed_form", "descent"} <= set(nav_paths("api", ".md"))


@pytest.mark.parametrize("module", public_modules())
def test_every_public_module_has_an_api_page_in_the_nav(module):
    assert module in nav_paths("api", ".md"), (
        f"nanosat_jax/{module}.py has no API page: add `      - {module}: api/{module}.md` "
        "to the API section of the nav in mkdocs.yml"
    )


def test_every_api_page_in_the_nav_is_a_module():
    # A page for a missing module would fail the site build later; say which one here.
    stale = set(nav_paths("api", ".md")) - set(public_modules()) - {"index"}
    assert not stale, f"mkdocs.yml lists API pages of modules that do not exist: {sorted(stale)}"
    assert (ROOT / "docs" / "api" / "index.md").is_file()


def test_every_notebook_is_in_the_nav_and_every_nav_notebook_exists():
    stored = sorted(p.stem for p in (ROOT / "notebooks").glob("*.ipynb"))
    listed = sorted(nav_paths("notebooks", ".ipynb"))
    assert stored and listed == stored


# Built from pieces so that this file does not match itself.
OUTSIDE = [
    ("a path into the team's shared folder", re.compile(re.escape(".." + "/shared"))),
    ("the team's notes file", re.compile(re.escape("PHYSICS" + ".md"))),
    ("an absolute path of the development machine", re.compile(r"(?<![\w.~-])/" + r"work(?![\w-])")),
]
SCANNED = ["README.md", "mkdocs.yml", "docs", "notebooks", "nanosat_jax", "tests"]
TEXT_SUFFIXES = {".md", ".py", ".ipynb", ".yml", ".yaml", ".toml", ".json", ".txt", ".js", ".cfg", ".csv"}


def scanned_files() -> list[Path]:
    files = []
    for name in SCANNED:
        path = ROOT / name
        candidates = [path] if path.is_file() else path.rglob("*")
        for p in candidates:
            hidden = any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(ROOT).parts)
            if p.is_file() and not hidden and p.suffix in TEXT_SUFFIXES:
                files.append(p)
    return files


def test_the_scan_sees_the_repository():
    names = {p.relative_to(ROOT).as_posix() for p in scanned_files()}
    assert {"README.md", "docs/physics.md", "nanosat_jax/motion.py", "tests/test_docs.py"} <= names
    assert any(n.endswith(".ipynb") for n in names)


def test_no_file_refers_to_a_path_outside_the_repository():
    found = []
    for path in scanned_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            for what, pattern in OUTSIDE:
                if pattern.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{lineno}: {what}: {line.strip()[:120]}")
    assert not found, "\n".join(found)


@pytest.mark.parametrize(
    "line, hit",
    [
        ("see " + ".." + "/shared/paper", True),
        ("notes in " + "PHYSICS" + ".md", True),
        ('open("/' + 'work/main/x")', True),
        ("File /" + "work/main/nanosat_jax/motion.py, line 3", True),
        ("conventions: docs/physics.md", False),
        ("a network/workflow and ./works", False),
    ],
)
def test_the_patterns_catch_what_they_should(line, hit):
    assert any(p.search(line) for _, p in OUTSIDE) is hit
