"""The tests' helpers live in one package (tests/support/): no test imports from conftest.py, which
holds the fixtures alone, and none imports a helper module from the top of tests/."""

from __future__ import annotations

import ast
from pathlib import Path

import support

TESTS = Path(__file__).resolve().parent
HELPERS = {p.stem for p in (TESTS / "support").glob("*.py")} - {"__init__"}


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name.split(".")[0] for name in names}


def test_no_test_imports_conftest_or_a_helper_outside_the_package() -> None:
    wrong = {
        str(path.relative_to(TESTS)): sorted(_imported_modules(path) & (HELPERS | {"conftest"}))
        for path in TESTS.rglob("*.py")
        if "support" not in path.relative_to(TESTS).parts
    }
    assert {path: names for path, names in wrong.items() if names} == {}
    assert not [p.name for p in TESTS.glob("*.py") if p.stem in HELPERS], "a helper left at the top of tests/"


def test_the_package_lists_every_helper_it_holds() -> None:
    listed = {line.split()[0] for line in (support.__doc__ or "").splitlines()[3:] if line.strip()}
    assert listed == HELPERS
