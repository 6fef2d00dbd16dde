"""`fleet experiment paper`: reproduce the paper's tables in the simulated fleet."""

from __future__ import annotations

import dataclasses
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fleet.cli.config_options import ConfigOptions, with_configs
from fleet.cli.options import DEFAULT_DATA_DIR

if TYPE_CHECKING:  # torch and the simulator load only when an experiment runs
    from fleet.experiments.noise import NoiseConfig

app = typer.Typer(help="Experiments on the simulated fleet.", no_args_is_help=True)


@app.command("paper")
def paper(
    scale: Annotated[
        str,
        typer.Option(
            help=(
                "small (minutes: 1,200 episodes per dataset), "
                "medium (the paper's fleet with 6,000 per dataset, about 20 minutes on two cores) "
                "or paper (the paper's ~28,000 per dataset, about an hour on two cores)."
            )
        ),
    ] = "small",
    episodes: Annotated[
        int | None, typer.Option(help="Training episodes per dataset (Lab and Home); default: the scale's.")
    ] = None,
    trials: Annotated[
        int | None, typer.Option(help="Live grasp trials per policy and robot; default: the scale's.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of fleets, homes, training and trials.")] = 0,
    depth: Annotated[
        bool,
        typer.Option(
            "--depth/--rgb",
            help=(
                "Models judge grasps by RGB and the robots' noisy depth images, "
                "or by RGB alone (the paper's)."
            ),
        ),
    ] = False,
    depth_reference: Annotated[
        str,
        typer.Option(
            help=(
                "What a depth model's channel is measured from: point (the grasp point) or floor "
                "(the height above the image's fitted floor plane)."
            )
        ),
    ] = "point",
    nmn_field: Annotated[
        bool,
        typer.Option(
            help=(
                "Robust-Grasp's noise network also gives each robot a field over the image "
                "(its error growing away from the image centre), not only the paper's constant "
                "per-robot term."
            )
        ),
    ] = False,
    grid: Annotated[
        int,
        typer.Option(
            help=(
                "Side of Robust-Grasp's grid of candidate patches (odd): 3, the paper's 9; 5 with "
                "--spacing 4 expresses errors between the paper's candidates."
            )
        ),
    ] = 3,
    spacing: Annotated[int, typer.Option(help="Pixels between neighbouring candidate patches.")] = 8,
    noise: Annotated[
        str,
        typer.Option(
            help=(
                "Robust-Grasp's distribution of a robot's offset: grid (a weight per candidate, the "
                "paper's) or gaussian (a continuous 2-D offset over the candidates)."
            )
        ),
    ] = "grid",
    view_channel: Annotated[
        bool,
        typer.Option(
            help=(
                "Every GPN's patches also say which way the image's v axis runs in the turned "
                "patch, so that under a tilted camera a network can tell an object below the grasp "
                "point from one above it."
            )
        ),
    ] = False,
    parallax_channel: Annotated[
        bool,
        typer.Option(
            help=(
                "Every GPN's patches also say which side of the grasp the camera's nadir lies and "
                "how far a point's height moves its floor in the image there, from each depth "
                "image's floor plane; needs --depth."
            )
        ),
    ] = False,
    floor_patches: Annotated[
        bool,
        typer.Option(
            help=(
                "Every GPN's patches show what a grasp meets: the image as the floor below each "
                "point shows it, centred where the jaws close; needs --depth."
            )
        ),
    ] = False,
    crossfit_folds: Annotated[
        int,
        typer.Option(
            min=0,
            help=(
                "Robust-Grasp's NMN first learns each robot's error from GPNs that never saw that "
                "robot's grasps (robots in this many folds, at least 2; as many as the robots: one "
                "robot out at a time), then its GPN learns on the patches the NMN says were "
                "executed; 0: the paper's order."
            ),
        ),
    ] = 0,
    crossfit_rounds: Annotated[
        int,
        typer.Option(
            min=1,
            help=(
                "Rounds of --crossfit-folds' GPNs: each after the first trains on the patches the "
                "NMN, warmed up on the round before, says were executed."
            ),
        ),
    ] = 1,
    stage1_epochs: Annotated[
        int | None, typer.Option(help="Epochs of GPN alone; default: the scale's (5).")
    ] = None,
    stage2_epochs: Annotated[
        int | None,
        typer.Option(help="Epochs of GPN and NMN together; default: the scale's (small 15, paper 8)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for results.md and its figures.")] = Path("docs"),
    work_dir: Annotated[
        Path,
        typer.Option(
            help="Folder for the experiment's store, logs and its four trained models (models/, "
            "for `fleet eval`); wiped first."
        ),
    ] = DEFAULT_DATA_DIR / "experiment",
    endpoint: Annotated[
        str, typer.Option(help="Router endpoint of the experiment's coordinator.")
    ] = "tcp/127.0.0.1:7457",
    workers: Annotated[
        int,
        typer.Option(
            min=0,
            help=(
                "Worker processes for the trainings and the live trials; 0: one per core this "
                "process may use (its CPU quota counted). The figures do not depend on it."
            ),
        ),
    ] = 0,
    reuse_store: Annotated[
        bool,
        typer.Option(
            help=(
                "Train and evaluate on the store an earlier run of the same scale "
                "and seed collected in --work-dir, instead of collecting again "
                "(a seed with no store there is collected)."
            )
        ),
    ] = False,
    seeds: Annotated[
        str | None,
        typer.Option(
            help=(
                "Comma-separated seeds (e.g. 0,1,2): run the experiment for each, "
                "in OUT/seed-N and WORK_DIR/seed-N, and write OUT/seeds.md, "
                "which says what holds in every seed of OUT run with these settings "
                "(seeds run earlier there join it through their seed-N/directions.json; "
                "it names the seeds it cannot count, and why). Overrides --seed."
            )
        ),
    ] = None,
) -> None:
    """Collect Lab and Home data through the fleet, train Patch-Grasp and Robust-Grasp, run the
    diagnosis, and write the tables."""
    from fleet.cli.common import setup_logging
    from fleet.experiments.paper import SCALES, PaperConfig, run_paper
    from fleet.experiments.seeds import run_seeds
    from learner.config import DEPTH_REFERENCES, ModelConfig
    from learner.errors import LearnerError
    from learner.train import TrainConfig

    if scale not in SCALES:
        raise typer.BadParameter(f"one of {', '.join(sorted(SCALES))}", param_hint="--scale")
    # Refused before collection starts, not when the first model is built half an hour in.
    if depth_reference not in DEPTH_REFERENCES:
        raise typer.BadParameter(f"one of {', '.join(DEPTH_REFERENCES)}", param_hint="--depth-reference")
    try:
        ModelConfig(grid=grid, spacing=spacing, noise=noise)
    except LearnerError as e:
        raise typer.BadParameter(str(e), param_hint="--grid, --spacing or --noise") from None
    try:
        TrainConfig(crossfit_folds=crossfit_folds, crossfit_rounds=crossfit_rounds)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--crossfit-folds or --crossfit-rounds") from None
    for wanted, flag in ((parallax_channel, "--parallax-channel"), (floor_patches, "--floor-patches")):
        if wanted and not depth:
            raise typer.BadParameter("made from the depth image: add --depth", param_hint=flag)
    try:
        seed_list = [int(s) for s in seeds.split(",")] if seeds else None
    except ValueError:
        raise typer.BadParameter(f"comma-separated integers, not {seeds!r}", param_hint="--seeds") from None
    setup_logging(False)
    command = _command_line()
    config = PaperConfig.at_scale(
        scale,
        episodes=episodes,
        trials=trials,
        seed=seed,
        depth=depth,
        depth_reference=depth_reference,
        nmn_field=nmn_field,
        grid=grid,
        spacing=spacing,
        noise=noise,
        view_channel=view_channel,
        parallax_channel=parallax_channel,
        floor_patches=floor_patches,
        crossfit_folds=crossfit_folds,
        crossfit_rounds=crossfit_rounds,
        stage1_epochs=stage1_epochs,
        stage2_epochs=stage2_epochs,
        out=out,
        work_dir=work_dir,
        endpoint=endpoint,
        command=command,
        reuse_store=reuse_store,
        workers=workers,
    )
    if seed_list:
        run_seeds(config, seed_list, progress=lambda msg: typer.echo(msg))
    else:
        run_paper(config, progress=lambda msg: typer.echo(msg))


# The noise experiment's settings, each option from its NoiseConfig field.
NOISE = ConfigOptions(
    "fleet.experiments.noise:NoiseConfig",
    "episodes_per_robot",
    "trials",
    "newcomer_trials",
    "seed",
    "stage1_epochs",
    "stage2_epochs",
    "oracle_k",
    "models",
    "depth",
    "parallax_channel",
    "floor_patches",
    "crossfit_folds",
    "out",
    "work_dir",
    "endpoint",
    "workers",
)


@app.command("seeds")
def seeds_summary(
    out: Annotated[Path, typer.Argument(help="The --out folder of `fleet experiment paper --seeds`.")],
    like: Annotated[
        int | None,
        typer.Option(help="Summarise the seeds run with this seed's settings; default: the lowest seed's."),
    ] = None,
) -> None:
    """Rewrite OUT/seeds.md from the seed records in OUT (seed-N/directions.json), running nothing:
    after records were copied in from another machine, or to see which seeds count together."""
    from fleet.experiments.seed_records import load_records
    from fleet.experiments.seeds import write_summary

    records, uncounted = load_records(out)
    if not records:
        raise typer.BadParameter(f"no seed record (seed-N/directions.json) in {out}", param_hint="OUT")
    chosen = next((r for r in records if r.seed == like), None) if like is not None else records[0]
    if chosen is None:
        raise typer.BadParameter(
            f"no record of seed {like} in {out} (there: {', '.join(str(r.seed) for r in records)})",
            param_hint="--like",
        )
    write_summary(out / "seeds.md", records, chosen.settings, uncounted)
    counted = [r.seed for r in records if r.settings == chosen.settings]
    typer.echo(f"wrote {out / 'seeds.md'}: seeds {', '.join(map(str, counted))}")


@app.command("noise")
@with_configs(config=NOISE)
def noise(*, config: NoiseConfig) -> None:
    """Robots whose errors go beyond the paper's (below and beyond the candidate spacing, rotation,
    scale, drift, a new robot): the NMN's shift error per robot on the paper's grid and those of
    --models, live success
    with and without correction beside the random policy, the untrained network, the depth heuristic
    and the oracle, a new robot's calibration curve and a drifting robot over time."""
    from fleet.cli.common import setup_logging
    from fleet.experiments.noise import run_noise, write_section

    setup_logging(False)
    try:
        config.noise_models()
    except ValueError as exc:  # before anything is collected
        raise typer.BadParameter(str(exc), param_hint="--models") from None
    config = dataclasses.replace(config, command=_command_line())
    results = run_noise(config, progress=lambda msg: typer.echo(msg))
    config.out.mkdir(parents=True, exist_ok=True)
    write_section(config.out / "results.md", results)
    typer.echo(f"wrote the noise section of {config.out / 'results.md'}")


def _command_line() -> str:
    """The command as the user typed it, for the report to say how to regenerate it."""
    return "fleet " + " ".join(shlex.quote(a) for a in sys.argv[1:])
