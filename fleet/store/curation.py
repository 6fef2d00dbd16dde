"""Curation: flagging bad episodes and correcting wrong labels, every change on record.

A flagged episode stays in the store but is left out of training, evaluation and exports
(fleet/store/export.py `usable`). A relabelled episode trains on the curator's label; the robot's
own is kept in `original_success` the first time it is changed, so no relabelling loses it. Each
change writes a CurationEvent (who, when, why, the labels before and after) in the same
transaction as the change itself, so the log and the episodes never disagree.

    fleet episodes flag 3f2a9c1e --reason "gripper camera fogged"
    fleet episodes relabel 3f2a9c1e --failure --reason "object slipped after the lift"
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from fleet.store.errors import CurationError
from fleet.store.schema import CurationEvent, EpisodeRow

FLAG = "flag"
UNFLAG = "unflag"
RELABEL = "relabel"
# An id given by its start must be at least this long: shorter ones match too much by accident.
MIN_PREFIX = 6


@dataclass(frozen=True)
class Change:
    episode_id: str
    action: str
    # False when the episode already was so (flagged, unflagged, labelled): nothing is recorded.
    changed: bool


def resolve(db: Session, ids: Sequence[str]) -> list[str]:
    """Full episode ids for `ids`, each a full id or the unique start of one (as in `episodes list`).

    Raises CurationError naming every id that matches none or several, so a typo changes nothing.
    """
    found, unknown, ambiguous = [], [], []
    for given in ids:
        matches = _matches(db, given)
        if len(matches) == 1:
            found.append(matches[0])
        else:
            (ambiguous if matches else unknown).append(given)
    if unknown or ambiguous:
        parts = [f"no episode {', '.join(unknown)}"] if unknown else []
        parts += [f"several episodes start with {', '.join(ambiguous)}"] if ambiguous else []
        raise CurationError("; ".join(parts), unknown=unknown, ambiguous=ambiguous)
    return found


def _matches(db: Session, given: str) -> list[str]:
    """The episode `given` names (a full id), else up to two whose id starts with it."""
    if db.get(EpisodeRow, given) is not None:
        return [given]
    if len(given) < MIN_PREFIX:
        return []
    query = select(EpisodeRow.episode_id).where(EpisodeRow.episode_id.startswith(given, autoescape=True))
    return list(db.scalars(query.limit(2)))


def flag(sessions: sessionmaker[Session], ids: Sequence[str], *, by: str, reason: str) -> list[Change]:
    """Flag episodes: left out of training, evaluation and exports from now on."""
    return _set_flag(sessions, ids, True, by=by, reason=reason)


def unflag(sessions: sessionmaker[Session], ids: Sequence[str], *, by: str, reason: str) -> list[Change]:
    """Take the flag off episodes: they count again."""
    return _set_flag(sessions, ids, False, by=by, reason=reason)


def _set_flag(
    sessions: sessionmaker[Session], ids: Sequence[str], value: bool, *, by: str, reason: str
) -> list[Change]:
    _require_reason(reason)
    action = FLAG if value else UNFLAG
    changes = []
    now = time.time()
    with sessions.begin() as db:
        for episode_id in dict.fromkeys(resolve(db, ids)):
            episode = db.get(EpisodeRow, episode_id, with_for_update=True)
            changed = episode.flagged != value
            if changed:
                episode.flagged = value
                db.add(CurationEvent(episode_id=episode_id, action=action, by=by, at=now, reason=reason))
            changes.append(Change(episode_id, action, changed))
    return changes


def relabel(
    sessions: sessionmaker[Session], episode_id: str, success: bool, *, by: str, reason: str
) -> Change:
    """Give an episode the label `success`, keeping the robot's own the first time."""
    _require_reason(reason)
    with sessions.begin() as db:
        (episode_id,) = resolve(db, [episode_id])
        episode = db.get(EpisodeRow, episode_id, with_for_update=True)
        before = episode.success
        if before == success:
            return Change(episode_id, RELABEL, False)
        if episode.original_success is None:
            episode.original_success = before
        episode.success = success
        db.add(
            CurationEvent(
                episode_id=episode_id,
                action=RELABEL,
                by=by,
                at=time.time(),
                reason=reason,
                success_before=before,
                success_after=success,
            )
        )
    return Change(episode_id, RELABEL, True)


def history(sessions: sessionmaker[Session], episode_id: str) -> list[CurationEvent]:
    """Every curation change of one episode, oldest first."""
    with sessions() as db:
        query = select(CurationEvent).where(CurationEvent.episode_id == episode_id)
        return list(db.scalars(query.order_by(CurationEvent.id)))


def last_change(sessions: sessionmaker[Session]) -> int:
    """The id of the newest curation change (0: none yet): a resumed export starts over if it moved."""
    with sessions() as db:
        return db.scalar(select(func.coalesce(func.max(CurationEvent.id), 0)))


def _require_reason(reason: str) -> None:
    if not reason.strip():
        raise CurationError("say why (a reason): every curation change is recorded with one")
