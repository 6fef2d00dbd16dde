"""Whether a home's owner allows collection (or training) now: the one rule everything asks.

Consent is on record when it was given (by whom, when), covers the scope asked for ("collect":
robots may collect there; "train": its episodes may train models), has not expired and has not
been withdrawn. Consent is judged on the wall clock, not the fleet's (a simulated clock may run
fast; an owner's "until June" does not).
"""

from __future__ import annotations

import time

from fleet.store.schema import Home

COLLECT = "collect"
TRAIN = "train"


def consent_problem(home: Home | None, scope: str, now: float | None = None) -> str | None:
    """Why `home` does not allow `scope` now, or None if it does."""
    now = time.time() if now is None else now
    if home is None:
        return "the home is not registered"
    if home.consent_at is None:
        return f"home {home.home_id} has no consent on record"
    if home.consent_withdrawn_at is not None:
        return f"home {home.home_id} withdrew consent"
    if home.consent_at > now:
        return f"home {home.home_id}'s consent starts later"
    if home.consent_expires is not None and now >= home.consent_expires:
        return f"home {home.home_id}'s consent expired"
    if scope not in (home.consent_scope or []):
        return f"home {home.home_id}'s consent does not cover {scope!r}"
    return None


def allows(home: Home | None, scope: str, now: float | None = None) -> bool:
    return consent_problem(home, scope, now) is None
