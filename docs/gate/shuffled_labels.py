"""What does a GPN trained on shuffled labels score, and which gate does it pass?

    .venv/bin/python docs/gate/shuffled_labels.py [--shuffles 3,4,5,6,7,8] [--inits 0,1,2]

On the synthetic world of tests/learner/test_metrics.py (a bright disc on a noisy floor; a grasp
succeeds when it lands within 5 px of the disc's centre; 900 training and 400 held-out grasps of
an accurate robot), this prints the held-out AUC of untrained networks (one per initial seed),
then, for each shuffle of the training labels, the model trained on them as `fleet train` trains
it: its AUC, its log-loss beside the base rate's, its AUC beside the untrained network it started
from, and the verdict of the gate without and with that last comparison. A figure of learning
that an untrained network already reaches shows nothing learnt.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))

from support.synthetic import make_dataset  # noqa: E402

from fleet.coordinator.model_registry import learning_gate  # noqa: E402
from fleet.training import train_model  # noqa: E402
from learner.config import ModelConfig  # noqa: E402
from learner.evaluate import evaluate  # noqa: E402
from learner.networks import RobustGrasp  # noqa: E402
from learner.train import TrainConfig  # noqa: E402

OLD_GATE_KEYS = ("heldout_auc_vs_untrained", "heldout_auc_vs_untrained_lo")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shuffles", default="3,4,5,6,7,8", help="seeds of the label permutations")
    ap.add_argument("--inits", default="0,1,2", help="initial seeds of the untrained networks shown")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="fleet-gate-"))
    train_records = make_dataset(tmp / "train", 900, seed=0, robots={"r0": (0, 0)})
    test_records = make_dataset(tmp / "test", 400, seed=1, robots={"r0": (0, 0)})
    blobs = tmp / "train" / "blobs"
    for path in (tmp / "test" / "blobs").rglob("*"):  # one blob root for both sets
        if path.is_file():
            target = blobs / path.relative_to(tmp / "test" / "blobs")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for seed in (int(s) for s in args.inits.split(",")):
        torch.manual_seed(seed)
        e = evaluate(RobustGrasp(ModelConfig(robot_ids=["r0"])), test_records, blobs, patch_only=True)
        print(f"untrained network, initial seed {seed}: held-out AUC {e.scores.auc}")

    config = TrainConfig(
        stage1_epochs=4, stage2_epochs=0, patch_only=True, batch_size=64, workers=0, turn=False, seed=0
    )
    print(
        "\n| shuffle | AUC [95%] | log-loss (base rate's) | AUC minus untrained's [95%] "
        "| gate without the untrained comparison | gate |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for shuffle in (int(s) for s in args.shuffles.split(",")):
        labels = np.random.default_rng(shuffle).permutation([r.success for r in train_records])
        shuffled = [
            dataclasses.replace(r, success=bool(y)) for r, y in zip(train_records, labels, strict=True)
        ]
        trained = train_model(
            shuffled, test_records, blobs, tmp / "models", ModelConfig(robot_ids=["r0"]), config,
            version=f"shuffled-{shuffle}",
        )  # fmt: skip
        m = json.loads(trained.manifest_path.read_text())["metrics"]
        # The earlier gate: the same figures, as if no untrained comparison had been asked for.
        old = learning_gate({k: v for k, v in m.items() if k not in OLD_GATE_KEYS})
        old_verdict = "passes" if old is not None and "untrained" in old else f"refused: {old}"
        new = learning_gate(m)
        print(
            f"| {shuffle} | {m['heldout_auc']:.3f} [{m['heldout_auc_lo']:.3f}, {m['heldout_auc_hi']:.3f}] "
            f"| {m['heldout_logloss']:.3f} ({m['heldout_base_logloss']:.3f}) "
            f"| {m['heldout_auc_vs_untrained']:+.3f} [{m['heldout_auc_vs_untrained_lo']:+.3f}, "
            f"{m['heldout_auc_vs_untrained_hi']:+.3f}] | {old_verdict} "
            f"| {'passes' if new is None else 'refused: ' + new} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
