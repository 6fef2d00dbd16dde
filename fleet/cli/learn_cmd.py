"""`fleet train` and `fleet eval`: Robust-Grasp on the fleet's episodes (`fleet export`: dataset_cmd.py).

fleet train --data-dir fleet-data                  # from the coordinator's store
fleet train --folder exported/ --held-out-home home-3
fleet eval models/m20261212-101500-123.json --folder exported/
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from fleet.cli.common import make_console
from fleet.cli.config_options import PATH_TEXT, ConfigOptions, Flag, with_configs
from fleet.cli.options import DEFAULT_DATA_DIR, DataDir, Db, has_store, store

if TYPE_CHECKING:  # torch and the learner load only when a command needs them
    from learner.config import ModelConfig
    from learner.data import EpisodeRecord
    from learner.evaluate import Evaluation
    from learner.train import TrainConfig

console = make_console()

# `fleet train`'s model and training settings, each option from its field.
MODEL = ConfigOptions(
    "learner.config:ModelConfig",
    "backbone",
    "patch_size",
    "spacing",
    "grid",
    "noise",
    "depth",
    "depth_reference",
    "drift",
    "pixel_field",
    "view_channel",
    "parallax_channel",
    "floor_patches",
    "camera_fov_deg",
    Flag("pretrained_path", "--pretrained", PATH_TEXT),
)
TRAINING = ConfigOptions(
    "learner.train:TrainConfig",
    "stage1_epochs",
    "stage2_epochs",
    "batch_size",
    "workers",
    "patch_only",
    "crossfit_folds",
    "crossfit_rounds",
    "seed",
    "turn",
    "colour",
    "device",
)


def _source(
    data_dir: Path, folder: Path | None, db: str | None, require_consent: bool = True
) -> tuple[list[EpisodeRecord], Path]:
    """(records, blob root) from a folder export or the coordinator's store."""
    from learner.data import read_records

    if folder is not None:
        return read_records(folder), folder / "blobs"
    from fleet.store.database import store_file
    from fleet.store.export import records

    if not has_store(data_dir, db):
        raise typer.BadParameter(f"no store at {store_file(data_dir)}; give --data-dir or --folder")
    with store(data_dir, db) as sessions:
        return list(records(sessions, require_consent=require_consent)), data_dir / "blobs"


@with_configs(model_config=MODEL, train_config=TRAINING)
def train(
    *,
    data_dir: Annotated[
        Path, typer.Option(help="The coordinator's data folder (its store is the dataset).")
    ] = DEFAULT_DATA_DIR,
    folder: Annotated[
        Path | None, typer.Option(help="A folder export to train on instead of the store.")
    ] = None,
    db: Db = None,
    out: Annotated[Path, typer.Option(help="Folder for the weight file and its manifest.")] = (
        DEFAULT_DATA_DIR / "models"
    ),
    held_out_home: Annotated[
        list[str] | None,
        typer.Option(
            help="Home to hold out for evaluation (repeatable); default: --held-out-share of the episodes."
        ),
    ] = None,
    held_out_share: Annotated[
        float,
        typer.Option(
            min=0.01,
            max=0.5,
            help="Share of the episodes held out for evaluation (stable by episode id) when no home is.",
        ),
    ] = 0.1,
    model_config: ModelConfig,
    train_config: TrainConfig,
    version: Annotated[str | None, typer.Option(help="Model version (default: from the time).")] = None,
    baseline: Annotated[
        Path | None,
        typer.Option(
            help="A model manifest to evaluate on the same held-out episodes, for the promotion gate."
        ),
    ] = None,
    require_consent: Annotated[
        bool,
        typer.Option(
            help="Train only on homes whose owner's consent covers training; --no-require-consent for a "
            "lab (withdrawn or expired consent still excludes a home)."
        ),
    ] = True,
) -> None:
    """Train Robust-Grasp (or Patch-Grasp) and write a versioned model with its held-out metrics.

    Under `torchrun --nproc_per_node=N -m fleet train ...` it trains data-parallel
    (DistributedDataParallel; gloo on CPU, nccl on GPU) on the same global batches; rank 0 writes
    the model.
    """
    from fleet.training import split_for_training, train_model
    from learner import distributed

    if distributed.init_from_env(train_config.device) and not distributed.is_main():
        console.quiet = True

    records, blob_root = _source(data_dir, folder, db, require_consent)
    train_set, eval_set = split_for_training(records, held_out_home or [], held_out_share)
    console.print(
        f"{len(train_set)} episodes to train on, {len(eval_set)} held out, "
        f"from {len({r.home_id for r in records})} homes"
    )
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} epochs"),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
    ) as bars:
        tasks: dict[str, int] = {}

        def progress(stage: str, epoch: int, epochs: int, loss: float, rate: float) -> None:
            if stage not in tasks:
                tasks[stage] = bars.add_task(stage, total=epochs, info="")
            bars.update(tasks[stage], completed=epoch, info=f"loss {loss:.4f}  {rate:,.0f} samples/s")

        trained = train_model(
            train_set,
            eval_set,
            blob_root,
            out,
            model_config,
            train_config,
            version=version,
            progress=progress,
            baseline=baseline,
            store_episodes=len(records),
            held_out={"homes": sorted(held_out_home or []), "share": held_out_share},
        )
    distributed.shutdown()
    if trained is None:  # another rank than 0 under torchrun
        return
    console.print(f"model {trained.version}: {trained.manifest_path}")
    import json

    m = json.loads(trained.manifest_path.read_text())["metrics"]
    if trained.evaluation is not None:
        console.print(scores_table(f"held out ({trained.version})", trained.evaluation))
    if "heldout_auc_vs_untrained" in m:
        console.print(
            f"the untrained network it started from, on the same held-out episodes: AUC "
            f"{m['untrained_heldout_auc']:.3f}; new minus untrained AUC {m['heldout_auc_vs_untrained']:+.3f} "
            f"[{m['heldout_auc_vs_untrained_lo']:+.3f}, {m['heldout_auc_vs_untrained_hi']:+.3f}]"
        )
    if baseline is not None and "logloss_vs_baseline" in m:
        console.print(
            f"baseline {baseline.name} on the same held-out episodes: "
            f"log-loss {m['baseline_heldout_logloss']:.4f}, AUC {m['baseline_heldout_auc']:.3f}; "
            f"new minus baseline log-loss {m['logloss_vs_baseline']:+.4f} "
            f"[{m['logloss_vs_baseline_lo']:+.4f}, {m['logloss_vs_baseline_hi']:+.4f}]"
        )


def scores_table(title: str, e: Evaluation, *, nmn: bool = True) -> Table:
    """The figures a constant cannot pass, each beside what a constant scores."""
    s = e.scores
    table = Table(title=f"{title}: {s.n} episodes, success rate {s.positive_rate:.1%}")
    table.add_column("metric")
    table.add_column("model")
    table.add_column("a constant")
    table.add_row("ROC-AUC [95%]", f"{s.auc.value:.3f} [{s.auc.lo:.3f}, {s.auc.hi:.3f}]", "0.500")
    table.add_row("log-loss", f"{s.logloss:.4f}", f"{s.base_logloss:.4f} (the base rate)")
    table.add_row(
        "log-loss minus the base rate's [95%]",
        f"{s.logloss_gain.value:+.4f} [{s.logloss_gain.lo:+.4f}, {s.logloss_gain.hi:+.4f}]",
        "0",
    )
    table.add_row("expected calibration error", f"{s.ece:.3f}", "0.000 (but ranks nothing)")
    table.add_row("accuracy", f"{s.accuracy:.1%}", f"{s.majority_rate:.1%} (the majority class)")
    table.add_row("GPN alone on the noisy patch: accuracy", f"{e.gpn_accuracy:.1%}", "")
    for robot, rec in sorted(e.recovery.items()) if nmn else ():
        (pu, pv), (tu, tv) = rec.predicted_shift_px, rec.true_shift_px
        table.add_row(
            f"NMN {robot}",
            f"top-1 {rec.top1:.1%} (well-defined {rec.well_defined_top1:.1%} of {rec.well_defined_n}); "
            f"mean shift {pu:+.1f},{pv:+.1f} px vs true {tu:+.1f},{tv:+.1f} "
            f"(error {rec.shift_error_px:.1f} px)",
            "top-1 11.1% (chance)",
        )
    return table


def eval_cmd(
    model: Annotated[Path, typer.Argument(help="A model manifest (.json).")],
    data_dir: DataDir = DEFAULT_DATA_DIR,
    folder: Annotated[
        Path | None, typer.Option(help="A folder export to evaluate on instead of the store.")
    ] = None,
    db: Db = None,
    home: Annotated[list[str] | None, typer.Option(help="Evaluate only on these homes (repeatable).")] = None,
    held_out: Annotated[
        bool,
        typer.Option(
            help="Only the episodes its training held out (the same split, redone on the store as it is now)."
        ),
    ] = False,
) -> None:
    """A model's AUC, log-loss and calibration beside a constant's, per robot, and where ground truth
    exists, NMN's recovery per robot."""
    from fleet.training import split_for_training
    from learner.evaluate import evaluate
    from learner.weights import load

    net, manifest = load(model)
    records, blob_root = _source(data_dir, folder, db)
    if held_out:
        split = manifest.get("dataset", {}).get("held_out")
        if split is None:
            raise typer.BadParameter(
                "its manifest does not say what its training held out", param_hint="--held-out"
            )
        records = split_for_training(records, split["homes"], split["share"])[1]
    if home:
        records = [r for r in records if r.home_id in set(home)]
    if not records:
        raise typer.BadParameter("no episodes to evaluate on")
    patch_only = manifest.get("kind") == "patch-grasp"
    result = evaluate(net, records, blob_root, patch_only=patch_only)
    title = f"{manifest['version']} ({manifest.get('kind')}){', held-out episodes' if held_out else ''}"
    console.print(scores_table(title, result, nmn=not patch_only))
    console.print(per_robot_table(records, result))


def per_robot_table(records: list[EpisodeRecord], e: Evaluation) -> Table:
    """Episodes, success rate and mean prediction per robot: where the figures above come from."""
    import numpy as np

    from learner.metrics import logloss

    table = Table(title="per robot")
    for col in ("robot", "episodes", "success rate", "mean predicted", "log-loss", "base rate's"):
        table.add_column(col)
    robots = np.array([r.robot_id for r in records])
    for robot in sorted(set(robots)):
        rows = robots == robot
        y, p = e.labels[rows], e.probabilities[rows]
        table.add_row(
            robot,
            str(int(rows.sum())),
            f"{y.mean():.1%}",
            f"{p.mean():.1%}",
            f"{logloss(p, y):.4f}",
            f"{logloss(np.full(len(y), y.mean()), y):.4f}",
        )
    return table
