"""`fleet experiment paper --seeds 0,1,2`: the experiment once per seed, and which of its
directions hold in every seed.

One seed's comparison can flip in the next (collection, split, training and live trials all
change with the seed), so a direction counts as reproduced only if it holds, with intervals
apart, in every seed. Each seed writes its own full report (`OUT/seed-N/results.md`) and what it
showed of each direction (`OUT/seed-N/directions.json`). The summary (`OUT/seeds.md`) is rewritten
after every seed from every such record in OUT whose settings are this run's: a run stopped part way
keeps what it found, and a seed run later (`--seeds 2`, even in another session) joins the seeds
already there. A record of other settings is left out, and the summary says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.experiments.paper import PaperConfig, paper_results
from fleet.experiments.report import (
    UNSEEN,
    Results,
    iv,
    restricted,
    robust_minus_patch,
    signed,
    write_report,
)
from fleet.experiments.seed_records import (
    SeedRecord,
    code_commit,
    load_records,
    save_record,
    settings_differ,
    settings_of,
)
from fleet.experiments.stats import fmt, wilson
from sim_fleet.bias import RobotBias

ROBUST_HOME = "Robust-Grasp / Home"
MIN_SEEDS = 3  # the fewest over which a direction that holds in every one counts as reproduced


@dataclass(frozen=True)
class Direction:
    """A claim the experiment makes, and how one seed's results show it: (figure, holds)."""

    claim: str
    measure: Callable[[Results], tuple[str, bool]]


def _above(a: tuple[int, int], b: tuple[int, int]) -> tuple[str, bool]:
    """Live success a against b: both figures, and whether a's interval lies above b's."""
    return f"{fmt(*a)} vs {fmt(*b)}", wilson(*a)[0] > wilson(*b)[1]


def _live(table: str, policy: str, against: str) -> Callable[[Results], tuple[str, bool]]:
    return lambda r: _above(getattr(r, table)[policy], getattr(r, table)[against])


def _auc_clear(r: Results) -> tuple[str, bool]:
    auc = r.table1[(ROBUST_HOME, UNSEEN)].scores.auc
    return iv(auc), auc.lo > 0.5


def _logloss_below_base(r: Results) -> tuple[str, bool]:
    gain = r.table1[(ROBUST_HOME, UNSEEN)].scores.logloss_gain
    return signed(gain), gain.hi < 0


def _gpn_executed(r: Results) -> tuple[str, bool]:
    auc = r.gpn_executed[ROBUST_HOME].scores.auc
    return iv(auc), auc.lo > 0.5


def _robust_beats_patch(r: Results) -> tuple[str, bool]:
    d = robust_minus_patch(r)
    return signed(d), d.hi < 0


def _calibration_lifts(biased_only: bool) -> Callable[[Results], tuple[str, bool]]:
    """Table 1e: Robust-Grasp (Home) calibrated on each unseen robot's first grasps against the
    same model as trained, on the robots' later grasps (the biased ones alone, or all)."""

    def measure(r: Results) -> tuple[str, bool]:
        before, after = (r.calibrated.get((ROBUST_HOME, how)) for how in ("as trained", "calibrated"))
        if before is None or after is None:
            return "not run", False
        robots = [rid for rid, b in r.unseen_robots.items() if not (biased_only and b.accurate)]
        if not robots:
            return "no biased unseen robot", False
        a, b = (restricted(e, r.unseen_later, robots).auc for e in (before, after))
        return f"{iv(a)} -> {iv(b)}", b.lo > a.hi

    return measure


def _home_beats_lab(r: Results) -> tuple[str, bool]:
    home, lab = (
        r.table1[(ROBUST_HOME, UNSEEN)].scores.auc,
        r.table1[("Robust-Grasp / Lab", UNSEEN)].scores.auc,
    )
    return f"{iv(home)} vs {iv(lab)}", home.lo > lab.hi


def _nmn_top1(r: Results) -> tuple[str, bool]:
    recovery = r.table1[(ROBUST_HOME, "Home")].recovery
    biased = {
        k: v for k, v in recovery.items() if not r.biases.get(k, RobotBias()).accurate and v.well_defined_n
    }
    if not biased:
        return "no biased robot", False
    worst = min(biased, key=lambda k: biased[k].well_defined_top1)
    return f"lowest {100 * biased[worst].well_defined_top1:.0f}% ({worst})", biased[
        worst
    ].well_defined_top1 >= 0.8


def _nmn_shift(r: Results) -> tuple[str, bool]:
    """The issue's NMN target: every biased Home robot's predicted mean shift within 1.5 px of its
    true mean shift, on its held-out grasps."""
    recovery = r.table1[(ROBUST_HOME, "Home")].recovery
    biased = {k: v for k, v in recovery.items() if not r.biases.get(k, RobotBias()).accurate}
    if not biased:
        return "no biased robot", False
    worst = max(biased, key=lambda k: biased[k].shift_error_px)
    return f"largest {biased[worst].shift_error_px:.1f} px ({worst})", biased[worst].shift_error_px <= 1.5


def _no_harm(r: Results) -> tuple[str, bool]:
    """Do no harm: no Home robot's live success with correction falls below the interval of its
    success without. The figure is the robot whose success correction changed most for the worse."""
    if not r.correction:
        return "not run", False

    def change(rid: str) -> float:
        (s0, n0), (s1, n1) = r.correction[rid]
        return s1 / n1 - s0 / n0

    worst = min(r.correction, key=change)
    without, with_ = r.correction[worst]
    harmed = [
        rid for rid, (before, after) in r.correction.items() if after[0] / after[1] < wilson(*before)[0]
    ]
    return f"{worst}: {fmt(*without)} -> {fmt(*with_)}", not harmed


def _target(r: Results) -> tuple[str, bool]:
    """The live target on the accurate robot: at least twice the random policy's success and the
    depth heuristic's plus 10 points, each with intervals apart, and at least 70% of the oracle's."""
    t = r.table3
    oracle = next(v for k, v in t.items() if k.startswith("Simulator oracle"))
    learned, random_, depth = (t[k][0] / t[k][1] for k in (LEARNED, RANDOM, DEPTH))
    lo = wilson(*t[LEARNED])[0]
    share = learned / max(oracle[0] / oracle[1], 1e-9)
    holds = (
        learned >= 2 * random_
        and lo > wilson(*t[RANDOM])[1]
        and learned >= depth + 0.10
        and lo > wilson(*t[DEPTH])[1]
        and share >= 0.7
    )
    figure = (
        f"{fmt(*t[LEARNED])}: {learned / max(random_, 1e-9):.1f}x random, "
        f"{100 * (learned - depth):+.0f} points over depth, {100 * share:.0f}% of the oracle"
    )
    return figure, holds


RANDOM = "Random policy (the data-collection policy)"
UNTRAINED = "Untrained network, same inference pipeline"
DEPTH = "Depth heuristic (centroid and axis, noisy depth)"
LEARNED = "Robust-Grasp trained on Home"
CORRECTED = "Robust-Grasp trained on Home, execution corrected by its NMN"

DIRECTIONS = [
    Direction(
        "Robust-Grasp (Home) ranks unseen-home grasps better than a constant (AUC interval above 0.5)",
        _auc_clear,
    ),
    Direction(
        "... and its log-loss there is below the base rate's (interval below zero)", _logloss_below_base
    ),
    Direction("Its GPN alone ranks the executed unseen-home patches better than a constant", _gpn_executed),
    Direction(
        (
            "Robust-Grasp beats Patch-Grasp on the biased robots' "
            "Home held-out log-loss (paired interval below zero)"
        ),
        _robust_beats_patch,
    ),
    Direction(
        "Home-trained Robust-Grasp ranks unseen homes better than Lab-trained (AUC intervals apart)",
        _home_beats_lab,
    ),
    Direction("NMN well-defined top-1 >= 80% for every biased Home robot", _nmn_top1),
    Direction(
        "NMN predicted mean shift within 1.5 px of the true one for every biased Home robot", _nmn_shift
    ),
    Direction(
        (
            "Calibrating each unseen robot on its first grasps (table 1e) raises Robust-Grasp (Home)'s "
            "AUC on the biased one's later grasps (intervals apart)"
        ),
        _calibration_lifts(biased_only=True),
    ),
    Direction(
        "... and on both unseen robots' later grasps (intervals apart)", _calibration_lifts(biased_only=False)
    ),
    Direction(
        "Live, accurate robot: Robust-Grasp (Home) above the random policy", _live("table3", LEARNED, RANDOM)
    ),
    Direction(
        "Live, accurate robot: above the untrained network through the same pipeline",
        _live("table3", LEARNED, UNTRAINED),
    ),
    Direction("Live, accurate robot: above the depth heuristic", _live("table3", LEARNED, DEPTH)),
    Direction(
        (
            "Live, accurate robot: the target (>= 2x random and >= depth + 10 points, "
            "intervals apart; >= 70% of the oracle)"
        ),
        _target,
    ),
    Direction(
        "Live, biased robot: Robust-Grasp (Home) above the random policy", _live("table2", LEARNED, RANDOM)
    ),
    Direction(
        "Live, biased robot: above Patch-Grasp (Home)",
        _live("table2", LEARNED, "Patch-Grasp trained on Home"),
    ),
    Direction(
        "Live, biased robot: the NMN's correction above no correction",
        _live("table2", CORRECTED, LEARNED),
    ),
    Direction(
        (
            "Live, biased robot: Robust-Grasp (Home) as the agents run it (correcting where its held-out "
            "evidence supports) above Patch-Grasp (Home), which has no noise model to correct with"
        ),
        _live("table2", CORRECTED, "Patch-Grasp trained on Home"),
    ),
    Direction(
        "Do no harm: no Home robot's live success with correction below the interval of its success without",
        _no_harm,
    ),
]


def record_of(res: Results, commit: str, command: str = "") -> SeedRecord:
    """What `res` shows of each direction, as its seed's record."""
    return SeedRecord(
        seed=res.config.seed,
        settings=settings_of(res.config),
        commit=commit,
        shown={d.claim: d.measure(res) for d in DIRECTIONS},
        command=command,
    )


def run_seeds(config: PaperConfig, seeds: Sequence[int], progress: Callable[[str], None] = print) -> Path:
    """Run the experiment for each seed in its own folders; return the summary's path."""
    summary = config.out / "seeds.md"
    commit = code_commit()  # the code as loaded now, not as the tree stands when a seed ends
    for i, seed in enumerate(seeds):
        progress(f"seed {seed} ({i + 1} of {len(seeds)})")
        one = dataclasses.replace(
            config, seed=seed, out=config.out / f"seed-{seed}", work_dir=config.work_dir / f"seed-{seed}"
        )
        res = paper_results(one, progress)
        write_report(one.out / "results.md", res)
        save_record(one.out, record_of(res, commit, config.command))
        records, uncounted = load_records(config.out)
        write_summary(summary, records, settings_of(config), uncounted)
        progress(f"wrote {one.out / 'results.md'} and {summary}")
    return summary


def _verdict(shown: Sequence[tuple[str, bool] | None]) -> str:
    """A direction is reproduced if every seed shows it; a seed whose code did not measure it
    leaves it unknown, unless another seed already refutes it."""
    if any(s is not None and not s[1] for s in shown):
        return "no"
    return "unknown" if any(s is None for s in shown) else "yes"


def write_summary(
    path: Path,
    records: Sequence[SeedRecord],
    settings: dict[str, Any] | None = None,
    uncounted: Sequence[str] = (),
) -> None:
    """The directions over the seeds of `records` whose settings are `settings` (the first
    record's when None); the page names every seed left out and why (`uncounted`: seed folders
    with no usable record)."""
    c = records[0].settings if settings is None and records else settings
    kept = [r for r in records if r.settings == c]
    if not kept:
        raise ValueError("no seed's record has this run's settings")
    left_out = [
        f"seed {r.seed}: run with {settings_differ(r.settings, c)}" for r in records if r.settings != c
    ]
    L = [
        "# The paper's experiment over seeds: which directions reproduce",
        "",
        (
            f"{c['scale'].capitalize()} scale, {c['episodes']:,} training episodes per dataset, "
            f"{c['trials']} live trials per cell."
        ),
        (
            "Each seed changes the fleets' homes and objects, "
            "the collection, the held-out split, training and the live trials."
        ),
        (
            "A direction counts as reproduced only if it holds, "
            "with intervals apart (95%), in every seed. Each seed's full"
        ),
        "tables are in `seed-N/results.md` beside this page, what it showed in `seed-N/directions.json`.",
        "",
        "Each seed as it ran (code commit, command):",
        "",
        *(f"- seed {r.seed}: {r.commit}, `{r.command or 'not recorded'}`" for r in kept),
    ]
    if len(kept) < MIN_SEEDS:
        L += [
            "",
            f"Only {len(kept)} seed{'s' if len(kept) > 1 else ''} counted, fewer than {MIN_SEEDS}: "
            "a yes below says the direction held in the seeds counted, not that it reproduces.",
        ]
    if len({r.commit for r in kept}) > 1:
        L += ["", "The seeds ran on different code: each figure is as its own seed's code measured it."]
    if left_out or uncounted:
        L += ["", "Not counted here:", "", *(f"- {line}" for line in [*left_out, *uncounted])]
    seeds = [r.seed for r in kept]
    L += [
        "",
        "| direction | " + " | ".join(f"seed {s}" for s in seeds) + " | reproduced |",
        "| --- | " + " | ".join("---" for _ in seeds) + " | --- |",
    ]
    for d in DIRECTIONS:
        shown = [r.shown.get(d.claim) for r in kept]
        cells = [
            "not measured" if s is None else f"{s[0]}: {'holds' if s[1] else 'does not hold'}" for s in shown
        ]
        L.append(f"| {d.claim} | " + " | ".join(cells) + f" | {_verdict(shown)} |")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")
