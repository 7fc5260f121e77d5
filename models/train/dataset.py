"""Synthetic ellipse data set for the ptzloc CNN (paper §III-C, §III-D.3).

Reads a folder written by ``ptzloc synth``::

    DIR/images/000000.png ...       RGB, square (299x299 by default)
    DIR/labels.jsonl                one JSON object per line:
        {"file": "images/000000.png", "present": true,
         "u": .., "v": .., "a": .., "b": .., "phi": ..}

Labels are in that image's pixels and radians: u right, v down, origin at the
top-left *corner* of the image (so the image centre is (W/2, H/2)), semi-axes
a >= b, phi the angle of the major axis from +u towards +v folded to
(-pi/2, pi/2], phi = 0 when (a - b)/a < 0.05. Rows with present=false carry zeros.

Input contract (the Rust inference replicates this exactly, see ``INPUT_SPEC``):

1. The image (or ROI) must be square; it is resized to S x S (S = network input
   size) with a separable triangle ("bilinear") filter whose support is widened
   by the downscale factor (anti-aliased), sampling at half-pixel centres
   (align_corners=False). This is PIL ``Image.resize(..., Image.BILINEAR)``
   and, up to +-2/255 rounding, ``image::imageops::resize(.., FilterType::Triangle)``.
   The resize produces uint8; anti-aliasing matters because a 448-px ROI shrinks
   3.5x and a plain 2x2 bilinear tap would skip parts of a 2-3 px LED outline.
2. Channel order R, G, B; layout NCHW; float32; value = uint8 / 255 (range [0, 1]).
   No mean/std normalisation.

Target contract (normalised by the image side W = H, so it is independent of
the resize): ``[present, u/W, v/H, a/W, b/W, phi/(pi/2)]`` with phi/(pi/2) in
(-1, 1]. The network's output uses the same units (see model.py).

All images are decoded and resized once and kept in memory as a uint8 tensor.
Augmentation is the dihedral group of the square (horizontal flip, vertical
flip, transpose) with the exact label transform, done per sample on batches.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

# (a - b)/a below which phi is meaningless (DESIGN.md, "Ellipse").
NEAR_CIRCLE = 0.05

INPUT_SPEC = {
    "layout": "NCHW",
    "dtype": "float32",
    "channels": "RGB",
    "scale": "uint8 / 255, range [0, 1], no mean/std",
    "resize": (
        "square image/ROI -> SxS, separable triangle filter, support scaled by the "
        "downscale factor (anti-aliased), half-pixel centres (align_corners=False), "
        "uint8 result; = PIL Image.resize(BILINEAR) ~ image::imageops::FilterType::Triangle"
    ),
}

TARGET_SPEC = {
    "columns": ["present", "u/W", "v/H", "a/W", "b/W", "phi/(pi/2)"],
    "pixels": "origin at the top-left corner of the image, u right, v down; W = H",
    "phi": "major-axis angle from +u towards +v, folded to (-pi/2, pi/2], 0 for near-circles",
}


class LabelError(ValueError):
    """A labels.jsonl row or image that does not fit the contract above."""


def fold_half_pi(phi: torch.Tensor | float):
    """Fold an angle (radians) into (-pi/2, pi/2]: orientation repeats every pi."""
    if isinstance(phi, torch.Tensor):
        return phi - math.pi * torch.ceil(phi / math.pi - 0.5)
    return phi - math.pi * math.ceil(phi / math.pi - 0.5)


@dataclass
class SynthSet:
    """Decoded images (uint8 [N,3,S,S]) and normalised targets (float32 [N,6])."""

    images: torch.Tensor
    targets: torch.Tensor
    files: list[str]
    source_size: int
    input_size: int

    def __len__(self) -> int:
        return self.images.shape[0]

    def subset(self, idx) -> "SynthSet":
        idx = torch.as_tensor(idx, dtype=torch.long)
        return SynthSet(
            self.images[idx], self.targets[idx], [self.files[i] for i in idx.tolist()],
            self.source_size, self.input_size,
        )


def load_image(path: Path, size: int) -> np.ndarray:
    """Decode one image and resize it per INPUT_SPEC; returns uint8 [3,S,S]."""
    with Image.open(path) as im:
        im = im.convert("RGB")
        if im.width != im.height:
            raise LabelError(
                f"{path}: image is {im.width}x{im.height}; only square images are allowed "
                "(a non-square resize would distort the ellipse labels)"
            )
        if im.width != size:
            im = im.resize((size, size), Image.BILINEAR)
        arr = np.asarray(im, dtype=np.uint8)
    return np.ascontiguousarray(arr.transpose(2, 0, 1))


def parse_label(row: dict, where: str, side: float) -> list[float]:
    """Turn one labels.jsonl object into a normalised target row."""
    for key in ("file", "present", "u", "v", "a", "b", "phi"):
        if key not in row:
            raise LabelError(f"{where}: missing key {key!r}; rows need file, present, u, v, a, b, phi")
    if not isinstance(row["present"], bool):
        raise LabelError(f"{where}: present = {row['present']!r}; allowed: true or false")
    if not row["present"]:
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    u, v, a, b, phi = (float(row[k]) for k in ("u", "v", "a", "b", "phi"))
    if not (a > 0 and 0 <= b <= a * (1 + 1e-6)):
        raise LabelError(f"{where}: a = {a}, b = {b}; need a > 0 and 0 <= b <= a")
    if not (-math.pi / 2 - 1e-6 < phi <= math.pi / 2 + 1e-6):
        raise LabelError(f"{where}: phi = {phi}; allowed (-pi/2, pi/2] radians")
    phi = fold_half_pi(phi)
    if (a - b) / a < NEAR_CIRCLE:
        phi = 0.0
    return [1.0, u / side, v / side, a / side, b / side, phi / (math.pi / 2)]


def load_synth(folder: str | Path, input_size: int, limit: int | None = None) -> SynthSet:
    """Load a ``ptzloc synth`` folder, resized to ``input_size`` (see INPUT_SPEC)."""
    folder = Path(folder)
    labels = folder / "labels.jsonl"
    if not labels.is_file():
        raise LabelError(f"{labels}: not found; expected a folder written by `ptzloc synth`")
    rows = []
    with labels.open() as f:
        for n, line in enumerate(f, 1):
            if line.strip():
                try:
                    rows.append((n, json.loads(line)))
                except json.JSONDecodeError as e:
                    raise LabelError(f"{labels}:{n}: not JSON ({e})") from None
            if limit is not None and len(rows) >= limit:
                break
    if not rows:
        raise LabelError(f"{labels}: no rows")
    images = np.empty((len(rows), 3, input_size, input_size), dtype=np.uint8)
    targets = np.empty((len(rows), 6), dtype=np.float32)
    files = []
    source_size = None
    for i, (n, row) in enumerate(rows):
        path = folder / str(row.get("file", ""))
        if source_size is None:
            with Image.open(path) as im:
                source_size = im.width
        with Image.open(path) as im:
            if im.width != source_size:
                raise LabelError(f"{path}: width {im.width} differs from the set's {source_size}")
        images[i] = load_image(path, input_size)
        targets[i] = parse_label(row, f"{labels}:{n}", float(source_size))
        files.append(str(row["file"]))
    return SynthSet(torch.from_numpy(images), torch.from_numpy(targets), files, source_size, input_size)


def split_train_val(data: SynthSet, val_frac: float) -> tuple[SynthSet, SynthSet]:
    """Deterministic split: the last ``val_frac`` of the rows are validation."""
    if not 0.0 < val_frac < 1.0:
        raise ValueError(f"val_frac = {val_frac}; allowed (0, 1)")
    n_val = max(1, int(round(len(data) * val_frac)))
    if n_val >= len(data):
        raise ValueError(f"{len(data)} images are too few for a validation split of {val_frac}")
    n = len(data)
    return data.subset(range(n - n_val)), data.subset(range(n - n_val, n))


def to_input(images_u8: torch.Tensor) -> torch.Tensor:
    """uint8 [N,3,S,S] -> float32 in [0,1] (INPUT_SPEC step 2)."""
    return images_u8.float().div_(255.0)


def augment_dihedral(images: torch.Tensor, targets: torch.Tensor, gen: torch.Generator):
    """Random flips/transpose per sample with the matching label transform.

    In normalised units (W = H = 1): a horizontal flip maps u -> 1 - u and
    phi -> -phi; a vertical flip v -> 1 - v, phi -> -phi; a transpose swaps u and
    v and maps phi -> pi/2 - phi. a and b are unchanged. phi is folded back to
    (-pi/2, pi/2] and kept 0 for near-circles; absent rows stay all zero.
    """
    n = images.shape[0]
    ops = torch.randint(0, 2, (n, 3), generator=gen).bool()
    out = torch.empty_like(images)
    t = targets.clone()
    present = t[:, 0] > 0.5
    phi = t[:, 5] * (math.pi / 2)
    for i in range(n):
        hf, vf, tr = ops[i].tolist()
        img = images[i]
        if tr:
            img = img.transpose(1, 2)
        if hf:
            img = img.flip(2)
        if vf:
            img = img.flip(1)
        out[i] = img
        if not present[i]:
            continue
        u, v, p = t[i, 1].item(), t[i, 2].item(), phi[i].item()
        if tr:
            u, v, p = v, u, math.pi / 2 - p
        if hf:
            u, p = 1.0 - u, -p
        if vf:
            v, p = 1.0 - v, -p
        a, b = t[i, 3].item(), t[i, 4].item()
        p = 0.0 if (a - b) / a < NEAR_CIRCLE else fold_half_pi(p)
        t[i, 1], t[i, 2], t[i, 5] = u, v, p / (math.pi / 2)
    return out, t
