"""Which stored episodes may leave the store, for training, evaluation or an export: one rule.

Consent first: only homes whose owner's consent covers training (or, for a lab that keeps no
consent records, every home that has not withdrawn it or let it expire); then curation: never a
flagged episode unless asked for (fleet/store/curation.py). Kept apart from the learner's records
(fleet/store/export.py), so that what reads only the store (the HF export, an import) does not
load torch with them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.consent import TRAIN, consent_problem
from fleet.store.schema import EpisodeRow, Home


def trainable_homes(sessions: sessionmaker[Session], require_consent: bool = True) -> list[str]:
    """Homes whose episodes may train models and leave the store in exports.

    With `require_consent`: those whose owner's consent covers training now. Without (a lab):
    every home except those whose consent was withdrawn or has expired (a forgotten home's
    consent is withdrawn, so it never comes back either way).
    """
    return [home for home, problem in _judged(sessions, require_consent).items() if problem is None]


def excluded_homes(sessions: sessionmaker[Session], require_consent: bool = True) -> dict[str, str]:
    """The homes `trainable_homes` leaves out, each with why (for a dataset card)."""
    return {home: problem for home, problem in _judged(sessions, require_consent).items() if problem}


def _judged(sessions: sessionmaker[Session], require_consent: bool) -> dict[str, str | None]:
    now = time.time()
    with sessions() as db:
        homes = list(db.scalars(select(Home).order_by(Home.home_id)))
    if require_consent:
        return {h.home_id: consent_problem(h, TRAIN, now) for h in homes}
    return {h.home_id: lab_problem(h, now) for h in homes}


def lab_problem(home: Home, now: float) -> str | None:
    """Why a lab (which keeps no consent records) may still not use a home: its consent was
    withdrawn or has expired."""
    if home.consent_withdrawn_at is not None:
        return f"home {home.home_id} withdrew consent"
    if home.consent_expires is not None and now >= home.consent_expires:
        return f"home {home.home_id}'s consent expired"
    return None


# The order exports stream episodes in: stable, and new episodes come last.
ORDER = (EpisodeRow.received_at, EpisodeRow.episode_id)


@dataclass(frozen=True)
class Selection:
    """Which stored episodes an export (or a training run) takes."""

    homes: tuple[str, ...] | None = None  # None: every home that consented
    robots: tuple[str, ...] | None = None  # None: every robot
    # Only homes whose owner's consent covers training; False for a lab (see trainable_homes).
    require_consent: bool = True
    # Flagged episodes are left out unless asked for.
    include_flagged: bool = False


def selected_homes(sessions: sessionmaker[Session], selection: Selection) -> list[str]:
    """The homes `selection` takes episodes of: those asked for, of those consent allows."""
    allowed = set(trainable_homes(sessions, selection.require_consent))
    return sorted(allowed if selection.homes is None else allowed & set(selection.homes))


def usable(
    sessions: sessionmaker[Session], selection: Selection, *, in_order: bool = False
) -> ColumnElement[bool]:
    """The episodes of `selection` that may be used, as a condition on the episodes table: the one
    rule that training, evaluation and every export share (consent, then flags).

    With `in_order`, for a query that walks ORDER's index a page at a time: the homes are then
    matched through an expression no index serves. Without table statistics, SQLite otherwise
    plans such a page on the home index and sorts every remaining episode for each one (15 ms a
    page of 256 at 20,000 episodes, growing with the store, against 1 ms walking the index).
    """
    homes = selected_homes(sessions, selection)
    home = func.coalesce(EpisodeRow.home_id, "") if in_order else EpisodeRow.home_id
    condition = home.in_(homes)
    if selection.robots is not None:
        condition &= EpisodeRow.robot_id.in_(list(selection.robots))
    if not selection.include_flagged:
        condition &= EpisodeRow.flagged.is_(False)
    return condition


def count(sessions: sessionmaker[Session], selection: Selection) -> int:
    """How many episodes `selection` holds now (for a progress bar)."""
    with sessions() as db:
        return db.scalar(select(func.count()).select_from(EpisodeRow).where(usable(sessions, selection)))
