"""The canary's rule alone: figures that must promote, must roll back and must wait; its error rate
by simulation (a model no better than the current one is promoted at most alpha of the time, also
while the whole fleet drifts); the choice of canaries."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.coordinator.canary import (
    OTHERS,
    SAME_ROBOTS,
    Action,
    CanaryConfig,
    Eligible,
    Tally,
    canary_count,
    choose_canaries,
    decide,
    describe,
    difference,
    figures_from_json,
    figures_json,
    look_points,
    weighted_history,
)

RULE = dict(min_grasps=60, max_grasps=240, alpha=0.05)


def test_look_points_every_minimum_and_last_at_the_maximum() -> None:
    assert look_points(60, 240) == [60, 120, 180, 240]
    assert look_points(40, 100) == [40, 80, 100]
    assert look_points(50, 50) == [50]


def test_newcombe_interval_matches_his_worked_example() -> None:
    # Newcombe (1998), Statistics in Medicine 17: 873-890, example (a): 56/70 - 48/80, method 10.
    c = difference(SAME_ROBOTS, Tally(56, 70), Tally(48, 80), z=1.959964)
    assert c.difference == pytest.approx(0.2)
    assert (round(c.lower, 4), round(c.upper, 4)) == (0.0524, 0.3339)


def test_a_clearly_better_model_is_promoted_at_its_first_look() -> None:
    d = decide(Tally(60, 100), Tally(90, 300), (Tally(95, 300), Tally(90, 300)), **RULE)
    assert d.action is Action.PROMOTE, d.reason
    assert [c.versus for c in d.figures.comparisons] == [SAME_ROBOTS, OTHERS]
    assert all(c.lower > 0 for c in d.figures.comparisons)
    assert (d.figures.look, d.figures.looks, d.figures.level) == (1, 4, pytest.approx(0.0125))
    assert "shown better than the same robots before" in d.reason and "the other robots" in d.reason


def test_a_clearly_worse_model_is_rolled_back_at_its_first_look() -> None:
    d = decide(Tally(8, 70), Tally(90, 300), (Tally(95, 300), Tally(90, 300)), **RULE)
    assert d.action is Action.ROLL_BACK and d.reason.startswith("shown worse than"), d.reason
    assert all(c.upper < 0 for c in d.figures.comparisons)


def test_nothing_is_decided_before_the_minimum_or_between_looks() -> None:
    assert (
        decide(Tally(59, 59), Tally(90, 300), (Tally(90, 300), Tally(90, 300)), **RULE).action
        is Action.CONTINUE
    )
    assert (
        decide(Tally(0, 59), Tally(90, 300), (Tally(90, 300), Tally(90, 300)), **RULE).action
        is Action.CONTINUE
    )
    # The first look was taken (and went on); at 100 grasps the next look (120) is not due yet.
    d = decide(Tally(100, 100), Tally(90, 300), (Tally(90, 300), Tally(90, 300)), **RULE, looks_done=1)
    assert d.action is Action.CONTINUE and "next look at 120" in d.reason and d.figures.look == 1


def test_an_undecided_look_waits_and_the_maximum_rolls_back() -> None:
    d = decide(Tally(21, 60), Tally(90, 300), (Tally(90, 300), Tally(90, 300)), **RULE)
    assert d.action is Action.CONTINUE and d.figures.look == 1
    d = decide(Tally(80, 240), Tally(90, 300), (Tally(270, 900), Tally(90, 300)), **RULE, looks_done=3)
    assert d.action is Action.ROLL_BACK and d.reason.startswith("not shown better within 240 grasps"), (
        d.reason
    )


def test_better_than_its_own_past_but_not_than_the_others_now_is_not_promoted() -> None:
    """The whole fleet got better meanwhile (light, tidier homes): the others show it."""
    d = decide(Tally(54, 120), Tally(90, 300), (Tally(180, 400), Tally(90, 300)), **RULE, looks_done=1)
    same, others = d.figures.comparisons
    assert same.lower > 0 and others.lower < 0 < others.upper
    assert d.action is Action.CONTINUE


def test_without_robots_outside_the_canary_the_same_robots_decide_alone() -> None:
    d = decide(Tally(60, 100), Tally(90, 300), None, **RULE)
    assert d.action is Action.PROMOTE and [c.versus for c in d.figures.comparisons] == [SAME_ROBOTS]


def test_a_canary_without_history_to_compare_with_is_not_promoted() -> None:
    d = decide(Tally(200, 240), Tally(0, 0), (Tally(90, 300), Tally(90, 300)), **RULE, looks_done=3)
    assert d.action is Action.ROLL_BACK and "no grasps to compare" in d.reason


def test_figures_survive_json_and_read_as_one_line() -> None:
    d = decide(Tally(60, 100), Tally(90, 300), (Tally(95, 300), Tally(90, 300)), **RULE)
    assert figures_from_json(figures_json(d.figures)) == d.figures
    line = describe(d.figures)
    assert "candidate 60.0% of 100" in line and "same robots before 30.0% of 300" in line
    assert "others meanwhile 31.7% of 300; others before 30.0% of 300" in line
    assert "vs the same robots before, less the other robots' change meanwhile: +28.3 points [" in line
    assert "look 1 of 4" in line


def _canary(
    rng: np.random.Generator,
    candidate: float,
    current: float,
    drift: float,
    others_current: float | None = None,
    **rule: float,
) -> Action:
    """One simulated canary: 500 grasps of history on each side, then the others grasping twice as
    fast as the canaries, everyone `drift` better during the canary than before. The other robots
    succeed `others_current` of the time on the current model (as often as the canaries: None)."""
    others_current = current if others_current is None else others_current
    history = Tally(rng.binomial(500, current), 500)
    others_before = Tally(rng.binomial(500, others_current), 500)
    c = o = Tally(0, 0)
    looks = 0
    while True:
        c = Tally(c.successes + rng.binomial(20, candidate + drift), c.trials + 20)
        o = Tally(o.successes + rng.binomial(40, others_current + drift), o.trials + 40)
        d = decide(c, history, (o, others_before), looks_done=looks, **rule)
        if d.action is not Action.CONTINUE:
            return d.action
        looks = d.figures.look


@pytest.mark.parametrize("drift", [0.0, 0.1], ids=["steady", "fleet-drifts-up"])
def test_a_model_no_better_than_the_current_one_is_promoted_at_most_alpha_of_the_time(drift: float) -> None:
    rng = np.random.default_rng(19)
    runs = 1500
    promoted = sum(_canary(rng, 0.3, 0.3, drift, **RULE) is Action.PROMOTE for _ in range(runs))
    # The bound is alpha = 5%; Bonferroni over the looks keeps it below (1.3% and 3.3% here).
    assert promoted / runs <= 0.05, promoted


def test_a_model_fifteen_points_better_is_promoted_most_of_the_time() -> None:
    # The price of the difference in differences' four rates: 85% here, where comparing with the
    # other robots' rates as they were promoted 96% (docs/operations.md).
    rng = np.random.default_rng(20)
    outcomes = [_canary(rng, 0.45, 0.3, 0.0, **RULE) for _ in range(300)]
    assert outcomes.count(Action.PROMOTE) / len(outcomes) >= 0.75


def test_canaries_unlike_the_other_robots_are_judged_by_the_change_not_by_the_robots() -> None:
    """Biased canaries (20% on the current model) beside accurate others (60%): a model 15 points
    better is promoted; canaries better than the others (50% against 20%) with the fleet drifting
    up 10 points do not get a model no better than the current one promoted. Compared with the
    other robots' rates as they were, the first was never promoted and the second 69% of the time."""
    rng = np.random.default_rng(21)
    better = [_canary(rng, 0.35, 0.2, 0.0, 0.6, **RULE) for _ in range(300)]
    assert better.count(Action.PROMOTE) / len(better) >= 0.75
    same = [_canary(rng, 0.5, 0.5, 0.1, 0.2, **RULE) for _ in range(1000)]
    assert same.count(Action.PROMOTE) / len(same) <= 0.05


def test_the_history_is_weighted_to_the_candidates_mix_of_robots() -> None:
    # r1 succeeds half the time and grasped a lot before; r2 a tenth, and grasps most during the canary.
    history = {"r1": Tally(500, 1000), "r2": Tally(10, 100)}
    candidate = {"r1": Tally(5, 10), "r2": Tally(9, 90)}
    weighted = weighted_history(candidate, history)
    assert weighted.rate == pytest.approx(0.1 * 0.5 + 0.9 * 0.1)  # pooled it would be 0.46
    assert weighted.trials == pytest.approx(1 / (0.01 / 1000 + 0.81 / 100))
    assert weighted_history({"r3": Tally(1, 5)}, history) == Tally(0, 0)


def _fleet(*robots: tuple[str, str, bool]) -> list[Eligible]:
    return [Eligible(r, h, k) for r, h, k in robots]


def test_canaries_are_spread_over_kinds_and_homes_deterministically() -> None:
    robots = _fleet(
        ("r1", "h1", True), ("r2", "h1", True), ("r3", "h2", True), ("r4", "h2", False), ("r5", "h3", False)
    )
    chosen = choose_canaries(0.25, robots, "v7")
    by_id = {r.robot_id: r for r in robots}
    assert len(chosen) == 2, "0.25 of 5 is 2 (ceil)"
    assert {by_id[r].known for r in chosen} == {True, False}
    assert len({by_id[r].home_id for r in chosen}) == 2
    assert choose_canaries(0.25, list(reversed(robots)), "v7") == chosen
    picks = {tuple(choose_canaries(0.25, robots, f"v{i}")) for i in range(20)}
    assert len(picks) > 1, "another model, other robots"
    wide = choose_canaries(0.6, robots, "v7")
    assert len(wide) == 3 and len({by_id[r].home_id for r in wide}) == 3


def test_how_many_canaries() -> None:
    one_kind = _fleet(("r1", "h1", True), ("r2", "h2", True), ("r3", "h1", True), ("r4", "h2", True))
    assert canary_count(0.25, one_kind) == 1
    assert canary_count(0.01, _fleet(("r1", "h1", True), ("r2", "h1", False), ("r3", "h1", True))) == 2
    assert canary_count(1.0, one_kind) == 3, "at least one robot stays on the current model"
    assert canary_count(0.25, _fleet(("r1", "h1", False))) == 1


def test_the_configuration_refuses_what_has_no_meaning() -> None:
    for bad in (dict(share=1.5), dict(min_grasps=0), dict(min_grasps=100, max_grasps=50), dict(alpha=0.0)):
        with pytest.raises(ValueError):
            CanaryConfig(**bad)
