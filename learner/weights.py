"""Weight files: safetensors (never a pickle) plus a JSON manifest that describes them.

The manifest holds the model config, backbone, version, dataset summary, metrics and the sha256
of the weight file; loading refuses a file whose hash does not match.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from learner.config import ModelConfig
from learner.errors import OutdatedWeightsError, WeightsError
from learner.networks import RobustGrasp

# /2: the small backbone normalizes after pooling and takes any patch side, and the NMN's scene
# encoder starts with a 4x4 stem. Files of /1 do not fit these layers: they are refused (retrain).
# /4: the config says what a depth model's fourth channel is measured from (depth_reference). A
# /3 file has no such key, and its depth models measured from the grasp point, the default: it
# loads as it was trained.
# /5: the NMN has a drift term (ModelConfig.drift, its clock and its `robot_drift` layer). A model
# without one is still written as /4, so that agents of the Fleet before /5 can run it; a /3 or /4
# file has none, and loads as it was trained.
# /6: the NMN has a per-robot field over the image (ModelConfig.pixel_field, its `robot_field` layer).
# As with /5, a model without one is written in the oldest format that holds it.
# /7: the GPN's patches may have a view channel (ModelConfig.view_channel); likewise.
# /8: the GPN's patches may have a parallax channel or show the floor below each point
# (ModelConfig.parallax_channel, floor_patches, camera_fov_deg); likewise.
FORMAT = "robust-grasp/8"
_FAMILY, _VERSION = FORMAT.split("/")
_WITHOUT_PARALLAX = "robust-grasp/7"
_WITHOUT_VIEW = "robust-grasp/6"
_WITHOUT_FIELD = "robust-grasp/5"
_WITHOUT_DRIFT = "robust-grasp/4"
_STILL_READ = ("robust-grasp/3", _WITHOUT_DRIFT, _WITHOUT_FIELD, _WITHOUT_VIEW, _WITHOUT_PARALLAX)


# The config keys each format added: a file written in an older format leaves them out, so that
# a Fleet of that format, which refuses a key it does not know, reads it.
_ADDED_KEYS = {
    "robust-grasp/5": ("drift", "drift_origin", "drift_span_s"),
    "robust-grasp/6": ("pixel_field",),
    "robust-grasp/7": ("view_channel",),
    "robust-grasp/8": ("parallax_channel", "floor_patches", "camera_fov_deg"),
}


def format_of(config: ModelConfig) -> str:
    """The oldest format that holds a model of `config`, so that older agents run what they can."""
    if config.parallax_channel or config.floor_patches:
        return FORMAT
    if config.view_channel:
        return _WITHOUT_PARALLAX
    if config.pixel_field:
        return _WITHOUT_VIEW
    return _WITHOUT_FIELD if config.drift else _WITHOUT_DRIFT


def config_in(fmt: str, config: ModelConfig) -> dict[str, Any]:
    """`config` as a manifest of format `fmt` writes it: without the keys of later formats
    (at their defaults there, which is what `format_of` chose `fmt` for)."""
    version = int(fmt.partition("/")[2])
    later = {k for f, keys in _ADDED_KEYS.items() if int(f.partition("/")[2]) > version for k in keys}
    return {k: v for k, v in config.to_dict().items() if k not in later}


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save(
    model: RobustGrasp,
    folder: Path,
    version: str,
    *,
    kind: str = "robust-grasp",
    metrics: dict[str, float] | None = None,
    dataset: dict[str, Any] | None = None,
) -> Path:
    """Write `<version>.safetensors` and `<version>.json` into `folder`; return the manifest path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    weights = folder / f"{version}.safetensors"
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(weights))
    fmt = format_of(model.config)
    manifest = {
        "format": fmt,
        "version": version,
        "kind": kind,
        "weights": weights.name,
        "sha256": sha256_of(weights),
        "size_bytes": weights.stat().st_size,
        "created_at": time.time(),
        "backbone": model.config.backbone,
        "config": config_in(fmt, model.config),
        "metrics": metrics or {},
        "dataset": dataset or {},
    }
    path = folder / f"{version}.json"
    path.write_text(json.dumps(manifest, indent=2))
    return path


def read_manifest(path: Path) -> dict[str, Any]:
    manifest = json.loads(Path(path).read_text())
    found = str(manifest.get("format"))
    if found in _STILL_READ:
        return manifest
    if found != FORMAT:
        family, _, version = found.partition("/")
        if family == _FAMILY and version.isdigit() and int(version) < int(_VERSION):
            raise OutdatedWeightsError(
                f"{path}: format {found!r}, written by an older Fleet; "
                f"this one reads {FORMAT}: retrain with `fleet train`"
            )
        raise WeightsError(f"{path}: not a {FORMAT} manifest (format {found!r})")
    return manifest


def save_received(folder: Path, version: str, learner_manifest: str, weights: bytes) -> Path:
    """Write a model received over the wire into `folder`; return its manifest's path.

    The file names are ours (`<version>.safetensors`, `<version>.json`; the version is an id of
    the protocol, without separators), never the name the received manifest gives: a manifest
    naming `../../x` must not choose where bytes are written. Both files are private (0600).
    """
    if not version or "/" in version or version.startswith("."):
        raise WeightsError(f"model version {version!r} cannot name a file")
    folder = Path(folder)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    manifest = json.loads(learner_manifest)
    manifest["weights"] = f"{version}.safetensors"
    _write_private(folder / manifest["weights"], weights)
    path = folder / f"{version}.json"
    _write_private(path, json.dumps(manifest, indent=2).encode())
    return path


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # O_CREAT's mode applies only to a new file


def load(manifest_path: Path, *, expected_sha256: str | None = None) -> tuple[RobustGrasp, dict[str, Any]]:
    """The model a manifest describes, after checking the weight file's sha256."""
    manifest_path = Path(manifest_path)
    manifest = read_manifest(manifest_path)
    name = str(manifest["weights"])
    if Path(name).name != name or name in ("", ".", ".."):
        raise WeightsError(f"{manifest_path}: weight file {name!r} must be a file name beside the manifest")
    weights = manifest_path.parent / name
    actual = sha256_of(weights)
    for expected in filter(None, (manifest["sha256"], expected_sha256)):
        if actual != expected:
            raise WeightsError(
                f"{weights}: sha256 {actual[:12]}... does not match {expected[:12]}...; refusing to load"
            )
    model = RobustGrasp(ModelConfig.from_dict(manifest["config"]))
    state = load_file(str(weights))
    missing, unexpected = model.load_state_dict(state, strict=True)
    if missing or unexpected:
        raise WeightsError(
            f"{weights}: does not fit the manifest's model "
            f"(missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    model.eval()
    return model, manifest


def state_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
