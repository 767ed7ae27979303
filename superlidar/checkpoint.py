"""One checkpoint format and one loader for every weights file: the densifier's, the lane model's,
their int8 calibrations and the training runs' ``last.pt`` / ``best.pt``.

A checkpoint is a ``torch.save`` of a plain dict: tensors, numbers, strings, lists and dicts only,
headed by ``format`` (:data:`FORMAT`) and ``kind`` (one of :data:`KINDS`). It is read with
``torch.load(..., weights_only=True)``, so a crafted file cannot run code: a pickled object or
function is refused before anything of it is built. Files written before the header existed (the
shipped ``weights/*.pt``) are recognised by their keys (:func:`kind_of`) and load as they are.
Every failure is one :class:`~superlidar.errors.InputError` line naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

from superlidar.errors import InputError, one_line

FORMAT = "superlidar-checkpoint/1"
KINDS = {"densifier": "densifier", "lanes": "lane-model",
         "densifier-int8": "densifier int8 calibration", "lanes-int8": "lane-model int8 calibration"}
"""kind -> what an error message calls it. A training run's ``last.pt`` is of its model's kind:
the weights plus the optimizer's state, the step and the run's settings."""


def kind_of(ckpt: object) -> str | None:
    """The kind of a loaded checkpoint: its header's, or for a file older than the header, the one
    its keys say (densifier: ``arch``, ``kwargs``, ``state_dict``; lane model: ``arch`` "laneatt",
    ``config``, ``state_dict``; int8 calibrations: ``observers`` and ``weights_sha256``, the
    densifier's with its ``blocks``). None: not a checkpoint of ours."""
    if not isinstance(ckpt, dict):
        return None
    if ckpt.get("format") == FORMAT:
        return ckpt.get("kind") if ckpt.get("kind") in KINDS else None
    keys = set(ckpt)
    if {"observers", "weights_sha256"} <= keys:
        return "densifier-int8" if "blocks" in keys else "lanes-int8"
    if ckpt.get("arch") == "laneatt" and {"config", "state_dict"} <= keys:
        return "lanes"
    if {"arch", "kwargs", "state_dict"} <= keys:
        return "densifier"
    return None


def save_checkpoint(path: str | Path, kind: str, payload: dict) -> None:
    """Write ``payload`` (plain data and tensors) under the header, atomically."""
    import torch

    from superlidar.io.atomic import atomic_path

    if kind not in KINDS:
        raise ValueError(f"unknown checkpoint kind {kind!r}")
    body = {k: v for k, v in payload.items() if k not in ("format", "kind")}
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save({"format": FORMAT, "kind": kind, **body}, tmp)


def _unreadable(exc: Exception) -> str:
    text = str(exc)
    glob = re.search(r"GLOBAL (\S+)", text)
    if glob:
        return f"it holds pickled code or objects ({glob.group(1)}), which are never run"
    if "Weights only load failed" in text or "PytorchStreamReader" in text or "invalid load key" in text:
        return "not a torch checkpoint file"
    return f"{type(exc).__name__}: {one_line(exc, 120)}"


def load_checkpoint(path: str | Path, kind: str | tuple[str, ...]) -> dict:
    """The checkpoint dict in ``path`` (tensors on the CPU), which must be of ``kind`` (or one of
    them); InputError for a missing file, one that is not a checkpoint, or another kind's."""
    import torch

    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    what = KINDS[kinds[0]]
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what} file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- whatever the file holds, it is not a checkpoint
        raise InputError(f"{path}: not a readable {what} checkpoint ({_unreadable(exc)})") from None
    got = kind_of(ckpt)
    if got is None:
        raise InputError(f"{path}: not a {what} checkpoint (no {FORMAT} header, nor the keys of one)")
    if got not in kinds:
        raise InputError(f"{path}: a {KINDS[got]} file, not a {what} checkpoint")
    return ckpt
