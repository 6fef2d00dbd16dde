"""The error tree (fleet/errors.py): every error Fleet raises on purpose is a FleetError that keeps
the standard-library base it had before, and the drawing shows exactly the classes there are.

    .venv/bin/python -m pytest -q tests/fleet/test_errors.py
"""

from __future__ import annotations

import ast
import builtins
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import fleet.errors
from agent.errors import AgentError, DriverNotFound
from fleet.admin.errors import AdminError, FleetFileError
from fleet.coordinator.errors import CoordinatorError, RegistryError, WorkerDied
from fleet.errors import FleetError
from fleet.protocol.errors import CredentialsError, ProtocolError, SignatureError, WireError
from fleet.protocol.refusals import Refusal
from fleet.store.errors import (
    BlobStoreError,
    CurationError,
    ExportError,
    ImportSourceError,
    LeaseLost,
    SchemaOutdated,
    StoreError,
)
from learner.errors import DatasetError, LearnerError, OutdatedWeightsError, WeightsError

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fleet", "agent", "learner", "sim_fleet")

# Each error as the code raises it, with the standard-library base an `except` written before the
# tree relies on (`except ValueError` around a fleet file, `except LookupError` around a driver).
OLD_BASES = [
    (ProtocolError(Refusal.BAD_ID, "robot id 'a b'"), ValueError),
    (SignatureError("model v1 is not signed"), ValueError),
    (CredentialsError("credentials bundle b lacks b/ca.pem"), ValueError),
    (BlobStoreError(28, "cannot store blob 0123abcd: No space left on device"), OSError),
    (SchemaOutdated("the database is at schema revision 0001: run `fleet db upgrade`"), RuntimeError),
    (LeaseLost("the control lease is no longer held by c1"), RuntimeError),
    (CurationError("no episode ffff", unknown=["ffff"]), ValueError),
    (ExportError("out/data holds Parquet files of something else"), RuntimeError),
    (ImportSourceError("in/ holds no Fleet export"), ValueError),
    (AdminError("no home 'h9'"), ValueError),
    (FleetFileError("home h1: unknown time zone 'Mars/Olympus'"), ValueError),
    (RegistryError("no model 'v9'"), LookupError),
    (WorkerDied("worker(s) ingest died; see the log above"), RuntimeError),
    (DriverNotFound("no robot driver 'nope'"), LookupError),
]


@pytest.mark.parametrize(("error", "old_base"), OLD_BASES, ids=[type(e).__name__ for e, _ in OLD_BASES])
def test_every_error_is_a_fleet_error_and_still_its_old_standard_library_base(
    error: Exception, old_base: type[Exception]
) -> None:
    assert isinstance(error, FleetError) and isinstance(error, old_base)
    with pytest.raises(old_base):  # what an `except` written before the tree sees
        raise error


def test_the_package_bases_are_fleet_errors() -> None:
    for base in (WireError, StoreError, AdminError, CoordinatorError, AgentError):
        assert issubclass(base, FleetError), base


def test_the_errors_keep_their_fields() -> None:
    blob = BlobStoreError(28, "No space left on device")
    assert (blob.errno, blob.strerror, str(blob)) == (
        28,
        "No space left on device",
        "[Errno 28] No space left on device",
    )
    refused = ProtocolError(Refusal.BAD_ID, "robot id 'a b'")
    assert (refused.reason, refused.detail, str(refused)) == (
        "bad_id",
        "robot id 'a b'",
        "bad_id: robot id 'a b'",
    )
    assert CurationError("x", unknown=["a"], ambiguous=["b"]).ambiguous == ("b",)


@pytest.mark.parametrize("error", [WeightsError(), OutdatedWeightsError(), DatasetError()])
def test_the_learners_errors_are_learner_errors_not_fleet_errors(error: Exception) -> None:
    # The learner imports nothing of ours (docs/architecture.md): its tree stands beside Fleet's.
    assert isinstance(error, LearnerError) and not isinstance(error, FleetError)


@dataclass(frozen=True)
class Drawn:
    name: str
    parent: str | None
    base: str | None  # the standard-library base in brackets
    module: str


# A class's line in the drawing: tree, name, [standard-library base], module, when it is raised.
LINE = re.compile(
    r"^(?P<tree>[│├└─ ]*)(?P<name>[A-Z]\w+)(?: \[(?P<base>\w+)\])?\s+(?P<module>[\w/]+\.py)\s+\S"
)


def drawing(doc: str) -> list[Drawn]:
    """The classes drawn in `doc`, each with its parent as the indentation says (4 columns a level)."""
    drawn, path = [], []
    for line in doc.splitlines():
        match = LINE.match(line)
        if match is None:
            continue
        depth = len(match["tree"]) // 4
        path = path[:depth] + [match["name"]]
        drawn.append(Drawn(match["name"], path[-2] if depth else None, match["base"], match["module"]))
    return drawn


def subclasses(cls: type) -> set[type]:
    found = set(cls.__subclasses__())
    for sub in list(found):
        found |= subclasses(sub)
    return found


ERRORS = {
    c.__name__: c for c in {FleetError, LearnerError} | subclasses(FleetError) | subclasses(LearnerError)
}


def test_the_drawing_shows_every_error_there_is_and_no_other() -> None:
    drawn = [d.name for d in drawing(fleet.errors.__doc__)]
    assert len(drawn) == len(set(drawn)), "a class drawn twice"
    assert len(ERRORS) == len(subclasses(FleetError) | subclasses(LearnerError)) + 2, (
        "two classes of one name"
    )
    assert set(drawn) == set(ERRORS)


@pytest.mark.parametrize("drawn", drawing(fleet.errors.__doc__), ids=lambda d: d.name)
def test_each_class_is_drawn_where_it_lives_under_its_parent_with_its_base(drawn: Drawn) -> None:
    cls = ERRORS[drawn.name]
    assert drawn.module == cls.__module__.replace(".", "/") + ".py"
    parent, *others = cls.__bases__
    assert parent.__name__ == (drawn.parent or "Exception")
    assert [b.__name__ for b in others] == ([drawn.base] if drawn.base else [])
    # and its package's errors.py draws its part of the tree too
    assert re.search(rf"\b{cls.__name__}\b", sys.modules[cls.__module__].__doc__)


def _exception_names() -> set[str]:
    std = {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, BaseException)}
    return std | set(ERRORS)


def test_no_error_class_is_defined_outside_an_errors_module() -> None:
    """One errors.py per package: a class that subclasses an exception anywhere else would be missing
    from the tree (and from this file's walk, which imports only the errors modules)."""
    names, strays = _exception_names(), []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if path.name == "errors.py":
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ClassDef):
                    bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
                    if bases & names:
                        strays.append(f"{path.relative_to(ROOT)}: {node.name}")
    assert strays == []
