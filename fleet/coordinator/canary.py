"""The canary's rule: is a model that passed the offline gate better, live, than the current one?

A gate-passing model goes first to a share of the robots (the canaries; `choose_canaries`), and
only after it has proved itself there to the whole fleet. It is judged on live grasp success,
against two references (`decide`):

- the same canary robots on the current model before (their history, weighted to the candidate's
  mix of robots): robot and home effects cancel, a change over time does not;
- the other robots' change on the current model over the same time: the canaries' gain over
  their own past minus the other robots' gain over theirs (during the canary against before it,
  weighted alike), a difference in differences. A change over time (light, wear, a season of
  clutter) cancels, and so do differences between robots. (The other robots' rates during the
  canary, compared as they were, carried those differences: in a demo run the canaries were the
  two biased robots, the others an accurate one at 89%, and two models that had passed the gate
  were rolled back as "shown worse than the other robots meanwhile" while against their own past
  they were within a few points of it, intervals across zero.)

It is promoted only when it is shown better than both: each one-sided lower bound above 0 (for a
difference of two success rates Newcombe's hybrid score interval; for the difference in
differences the same construction over four rates, Zou and Donner's MOVER). By the
intersection-union principle no correction is owed for asking both, and the chance of promoting
a model no better than the current one is bounded by the level of the one comparison that is
unbiased. The test looks at the data at `min_grasps` candidate grasps, then
every `min_grasps` more, and last at `max_grasps` (K looks in all); each look tests at alpha / K
(Bonferroni), so over the whole canary P(false promotion) <= alpha, however the looks fall.
It is rolled back at a look where it is shown worse than either reference, and at `max_grasps` if
it has not been shown better by then: a new model reaches the fleet only once it has proved
itself, not because nothing was proved against it.
"""

from __future__ import annotations

import enum
import hashlib
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from statistics import NormalDist

SAME_ROBOTS = "same_robots"
OTHERS = "others"


@dataclass(kw_only=True)
class CanaryConfig:
    # Share of the robots a model that passed the offline gate goes to first (at least one robot of
    # each kind the current model's noise network knows and does not, where others are left on the
    # current model); it reaches the rest only once it is shown better live (docs/operations.md).
    # 0: no canary, straight to the fleet.
    share: float = 0.0
    # Candidate grasps on the canaries before the first look, and between two looks.
    min_grasps: int = 60
    # Candidate grasps by which it must have been shown better, or it is rolled back.
    max_grasps: int = 240
    # The chance, at most, that a model no better live than the current one is promoted.
    alpha: float = 0.05
    # Seconds between two reads of the canary's figures from the store.
    every_s: float = 5.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0:
            raise ValueError(f"the canary share must be between 0 and 1, not {self.share}")
        if not 1 <= self.min_grasps <= self.max_grasps:
            raise ValueError(
                f"canary grasps: need 1 <= minimum ({self.min_grasps}) <= maximum ({self.max_grasps})"
            )
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"the canary's alpha must be between 0 and 1, not {self.alpha}")


@dataclass(frozen=True)
class Tally:
    """Grasps and successes; fractional where a history was weighted (its effective size)."""

    successes: float
    trials: float

    @property
    def rate(self) -> float | None:
        return self.successes / self.trials if self.trials else None


@dataclass(frozen=True)
class Comparison:
    """The candidate's success rate minus a reference's, with the interval whose one-sided bounds
    are tested (None and [-1, 1] while either side has no grasps)."""

    versus: str
    difference: float | None
    lower: float
    upper: float


@dataclass(frozen=True)
class Figures:
    candidate: Tally
    same_robots: Tally
    others: Tally | None  # None: no robot is left outside the canary
    comparisons: tuple[Comparison, ...]
    look: int  # looks taken, this one included
    looks: int  # looks in all
    level: float  # one-sided level of each look's tests: alpha / looks
    # The other robots on the current model before the canary, weighted to their mix during it
    # (None in figures recorded before the comparison was a difference in differences).
    others_before: Tally | None = None


class Action(enum.StrEnum):
    CONTINUE = "continue"
    PROMOTE = "promote"
    ROLL_BACK = "roll_back"


@dataclass(frozen=True)
class Decision:
    action: Action
    reason: str
    figures: Figures


def look_points(min_grasps: int, max_grasps: int) -> list[int]:
    """Candidate grasps at which the test looks: every `min_grasps`, and last at `max_grasps`."""
    return [*range(min_grasps, max_grasps, min_grasps), max_grasps]


def decide(
    candidate: Tally,
    same_robots: Tally,
    others: tuple[Tally, Tally] | None,
    *,
    min_grasps: int,
    max_grasps: int,
    alpha: float,
    looks_done: int = 0,
) -> Decision:
    """Continue, promote or roll back, with the figures and their intervals.

    `candidate`: the canaries' grasps on the candidate; `same_robots`: the same robots' on the
    current model before; `others`: the other robots' on the current model during the canary and
    before it (weighted to their mix during it), or None when there are none. `looks_done`: looks
    already taken (persisted across restarts): a decision other than CONTINUE is taken only at a
    new look.
    """
    points = look_points(min_grasps, max_grasps)
    level = alpha / len(points)
    z = NormalDist().inv_cdf(1.0 - level)
    comparisons = [difference(SAME_ROBOTS, candidate, same_robots, z)]
    meanwhile, before = others if others is not None else (None, None)
    if others is not None:
        terms = ((1, candidate), (-1, same_robots), (-1, meanwhile), (1, before))
        comparisons.append(combination(OTHERS, terms, z))
    due = sum(1 for p in points if candidate.trials >= p)
    figures = Figures(
        candidate,
        same_robots,
        meanwhile,
        tuple(comparisons),
        max(due, looks_done),
        len(points),
        level,
        before,
    )
    if due <= looks_done:
        next_at = points[min(looks_done, len(points) - 1)]
        return Decision(Action.CONTINUE, f"{candidate.trials:.0f} grasps; next look at {next_at}", figures)
    worse = [c for c in comparisons if c.upper < 0.0]
    if worse:
        return Decision(Action.ROLL_BACK, "shown worse than " + _against(worse), figures)
    if all(c.lower > 0.0 for c in comparisons):
        return Decision(Action.PROMOTE, "shown better than " + _against(comparisons), figures)
    if candidate.trials >= max_grasps:
        return Decision(
            Action.ROLL_BACK,
            f"not shown better within {max_grasps} grasps: " + _against(comparisons),
            figures,
        )
    return Decision(Action.CONTINUE, f"look {due} of {len(points)}: not decided", figures)


def difference(versus: str, a: Tally, b: Tally, z: float) -> Comparison:
    """a's rate minus b's with Newcombe's hybrid score interval (his method 10), at z each side."""
    return combination(versus, ((1, a), (-1, b)), z)


def combination(versus: str, terms: Sequence[tuple[int, Tally]], z: float) -> Comparison:
    """The sum of coefficient x rate over `terms` (independent proportions), with the interval that
    recovers its variance from each rate's Wilson interval (MOVER, Zou and Donner 2008): for two
    terms of +1 and -1, Newcombe's method 10."""
    if not all(t.trials for _, t in terms):
        return Comparison(versus, None, -1.0, 1.0)
    value = low = high = 0.0
    for c, t in terms:
        lo, hi = wilson(t.successes, t.trials, z)
        down, up = (t.rate - lo, hi - t.rate) if c > 0 else (hi - t.rate, t.rate - lo)
        value += c * t.rate
        low += (c * down) ** 2
        high += (c * up) ** 2
    return Comparison(versus, value, value - math.sqrt(low), value + math.sqrt(high))


def wilson(successes: float, n: float, z: float) -> tuple[float, float]:
    """The Wilson score interval of a proportion, at z each side (the experiments have their own:
    the coordinator does not import the experiments)."""
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def weighted_history(candidate: dict[str, Tally], history: dict[str, Tally]) -> Tally:
    """The canaries' history on the current model, each robot weighted by its share of the candidate's
    grasps, as a tally of its effective size (Kish's): a robot that grasped more before than during the
    canary then counts no more than it does in the candidate's figure, so the mix of robots is the same
    on both sides of the comparison."""
    robots = [r for r, t in candidate.items() if t.trials and history.get(r, Tally(0, 0)).trials]
    total = sum(candidate[r].trials for r in robots)
    if not total:
        return Tally(0, 0)
    weights = {r: candidate[r].trials / total for r in robots}
    rate = sum(w * history[r].rate for r, w in weights.items())
    size = 1.0 / sum(w * w / history[r].trials for r, w in weights.items())
    return Tally(rate * size, size)


def pooled(tallies: dict[str, Tally]) -> Tally:
    return Tally(sum(t.successes for t in tallies.values()), sum(t.trials for t in tallies.values()))


@dataclass(frozen=True)
class Eligible:
    """A robot that may be a canary: online, with grasps on the current model."""

    robot_id: str
    home_id: str
    known: bool  # the current model's noise network has this robot


def canary_count(share: float, robots: Sequence[Eligible]) -> int:
    """ceil(share x robots), raised to one robot of each kind present (known to the noise network or
    not), and kept below all of them so that others stay on the current model to compare with."""
    n = len(robots)
    if n <= 1:
        return n
    kinds = len({r.known for r in robots})
    return min(n - 1, max(math.ceil(share * n), kinds, 1))


def choose_canaries(share: float, robots: Sequence[Eligible], salt: str) -> list[str]:
    """The canaries, spread first over the kinds (known or not), then over homes; ties broken by a hash
    of `salt` (the candidate's version) and the robot id: deterministic, yet not the same robots for
    every canary."""
    left = sorted(robots, key=lambda r: hashlib.sha256(f"{salt}/{r.robot_id}".encode()).hexdigest())
    per_kind: dict[bool, int] = {}
    per_home: dict[str, int] = {}
    chosen: list[str] = []
    for _ in range(canary_count(share, robots)):
        pick = min(left, key=lambda r: (per_kind.get(r.known, 0), per_home.get(r.home_id, 0)))
        left.remove(pick)
        per_kind[pick.known] = per_kind.get(pick.known, 0) + 1
        per_home[pick.home_id] = per_home.get(pick.home_id, 0) + 1
        chosen.append(pick.robot_id)
    return sorted(chosen)


def _against(comparisons: Sequence[Comparison]) -> str:
    return " and ".join(f"{_NAMES[c.versus]} ({_points(c)})" for c in comparisons)


_NAMES = {
    SAME_ROBOTS: "the same robots before",
    OTHERS: "the same robots before, less the other robots' change meanwhile",
}


def _points(c: Comparison) -> str:
    if c.difference is None:
        return "no grasps to compare"
    return f"{100 * c.difference:+.1f} points [{100 * c.lower:+.1f}, {100 * c.upper:+.1f}]"


def describe(f: Figures) -> str:
    """One line of the figures: each group's success rate, each difference with its interval."""
    parts = [f"candidate {_rate(f.candidate)}", f"same robots before {_rate(f.same_robots)}"]
    if f.others is not None:
        parts.append(f"others meanwhile {_rate(f.others)}")
    if f.others_before is not None:
        parts.append(f"others before {_rate(f.others_before)}")
    parts += [f"vs {_NAMES[c.versus]}: {_points(c)}" for c in f.comparisons]
    parts.append(f"look {f.look} of {f.looks} at one-sided {100 * f.level:.2g}%")
    return "; ".join(parts)


def _rate(t: Tally) -> str:
    return "-" if t.rate is None else f"{100 * t.rate:.1f}% of {t.trials:.0f}"


def figures_json(f: Figures) -> dict:
    """The figures as plain JSON (the canary's row, events)."""
    return asdict(f)


def figures_from_json(data: dict) -> Figures:
    others, before = data.get("others"), data.get("others_before")
    return Figures(
        Tally(**data["candidate"]),
        Tally(**data["same_robots"]),
        Tally(**others) if others is not None else None,
        tuple(Comparison(**c) for c in data["comparisons"]),
        data["look"],
        data["looks"],
        data["level"],
        Tally(**before) if before is not None else None,
    )
