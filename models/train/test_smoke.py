"""Smoke test of the training pipeline on a real ``ptzloc synth`` folder.

    PTZLOC_SMOKE_DATA=/path/to/synth /path/to/python -m pytest models/train/test_smoke.py

The folder must hold at least 32 images (both with and without a ring). Without
PTZLOC_SMOKE_DATA the tests FAIL (CI must not skip them silently). They train a
tiny network (width 0.35, input 64), check that the loss falls when one batch of
8 is overfitted for 30 steps, run the train.py command for a few steps, export
fp32 and int8 ONNX and run both with onnxruntime. About a minute on 2 CPU cores.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import export  # noqa: E402
import train  # noqa: E402
from dataset import load_synth, to_input  # noqa: E402
from model import EllipseNet, ellipse_loss  # noqa: E402

MIN_IMAGES = 32


def smoke_dir() -> Path:
    value = os.environ.get("PTZLOC_SMOKE_DATA")
    if not value:
        pytest.fail("PTZLOC_SMOKE_DATA is not set; point it at a folder written by "
                    "`ptzloc synth --count 64` (at least 32 images)")
    path = Path(value)
    if not (path / "labels.jsonl").is_file():
        pytest.fail(f"PTZLOC_SMOKE_DATA = {path}: no labels.jsonl there; expected a `ptzloc synth` folder")
    return path


def test_overfit_one_batch_loss_falls():
    torch.set_num_threads(2)
    torch.manual_seed(0)
    data = load_synth(smoke_dir(), 64, limit=256)
    assert len(data) >= MIN_IMAGES, f"{len(data)} images; the smoke set needs at least {MIN_IMAGES}"
    present = torch.nonzero(data.targets[:, 0] > 0.5).flatten()
    absent = torch.nonzero(data.targets[:, 0] < 0.5).flatten()
    assert len(present) >= 4 and len(absent) >= 4, "the smoke set needs >= 4 images with and without a ring"
    idx = torch.cat([present[:4], absent[:4]])
    x, y = to_input(data.images[idx]), data.targets[idx]
    net = EllipseNet(0.35, dropout=0.0, input_size=64)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(30):
        loss, _ = ellipse_loss(net.forward_raw(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(np.isfinite(losses))
    # Overfitting 8 images must at least halve the loss; the mean of the last 5 steps
    # smooths Adam's step-to-step jitter.
    assert np.mean(losses[-5:]) < 0.5 * losses[0], f"losses {losses[0]:.3f} -> {losses[-5:]}"


def test_train_command_then_export_runs_in_onnxruntime(tmp_path):
    data_dir = smoke_dir()
    rc = train.main(["--data", str(data_dir), "--out", str(tmp_path), "--width", "0.35", "--input", "64",
                     "--epochs", "1", "--batch", "8", "--max-steps", "4", "--limit", "64", "--seed", "0"])
    assert rc == 0
    ckpt = tmp_path / "ellipse_cnn.pt"
    log = json.loads((tmp_path / "ellipse_cnn.train.json").read_text())
    assert ckpt.is_file() and len(log["step_losses"]) == 4
    assert all(np.isfinite(log["step_losses"]))

    report = export.export(ckpt, data_dir, tmp_path, calib_count=16, formats=("qdq",))
    assert report["fp32"]["vs_torch"]["tolerance_ratio"] <= 1.0
    x = to_input(load_synth(data_dir, 64, limit=2).images).numpy()[:1]
    for name in ("ellipse_cnn.onnx", "ellipse_cnn.int8.onnx"):
        sess = ort.InferenceSession(str(tmp_path / name), providers=["CPUExecutionProvider"])
        inp, out = sess.get_inputs()[0], sess.get_outputs()[0]
        assert (inp.name, list(inp.shape), out.name) == ("input", [1, 3, 64, 64], "output")
        y = sess.run(["output"], {"input": x})[0]
        assert y.shape == (1, 6) and np.isfinite(y).all()
        # Contract ranges: sigmoids in [0, 1], phi/(pi/2) in [-1, 1].
        assert (0.0 <= y[0, 1:5]).all() and (y[0, 1:5] <= 1.0).all(), y
        assert -1.0 <= y[0, 5] <= 1.0, y

    # The fp16 form of the same file: float32 in and out, the backbone in half. Half keeps ~3
    # significant digits, so the normalised outputs agree with fp32 within 0.01 (4.5 px of a
    # 448-px ROI) and the logit within 0.05 (the shipped model: 0.0087 at most on 200 images).
    fp16 = tmp_path / "ellipse_cnn.fp16.onnx"
    rep = export.fp16_onnx(tmp_path / "ellipse_cnn.onnx", data_dir, fp16, calib_count=16)
    half = [t for t in onnx.load(str(fp16)).graph.initializer
            if t.data_type == onnx.TensorProto.FLOAT16]
    assert len(half) > 0, "no half-precision weights"
    assert rep["vs_fp32"]["per_column_max"]["u/W"] < 0.01, rep["vs_fp32"]
    assert max(rep["vs_fp32"]["per_column_max"][c] for c in ("v/H", "a/W", "b/W")) < 0.01, rep
    assert rep["vs_fp32"]["per_column_max"]["presence_logit"] < 0.05, rep["vs_fp32"]
    sess = ort.InferenceSession(str(fp16), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].type == "tensor(float)" and sess.get_outputs()[0].type == "tensor(float)"


def test_two_folders_are_split_each_on_its_own_and_must_share_a_size(tmp_path):
    """`--data A B`: each folder gives its own last 10 % as validation rows, so the validation
    holds rows of both; folders of different image sizes are refused by name."""
    data_dir = smoke_dir()
    a = load_synth(data_dir, 64, limit=40)
    b = load_synth(data_dir, 64, limit=20)
    parts = [train.split_train_val(d, 0.1) for d in (a, b)]
    tr, va = (train.concat([p[i] for p in parts]) for i in (0, 1))
    assert (len(tr), len(va)) == (36 + 18, 4 + 2)
    # The validation rows are each folder's last ones, in order.
    assert va.files == a.files[36:40] + b.files[18:20]
    assert torch.equal(va.images[4:], b.images[18:20])
    other = train.SynthSet(b.images, b.targets, b.files, b.source_size + 1, b.input_size)
    with pytest.raises(ValueError, match="differ in image size"):
        train.concat([a, other])
    # And the command trains on both.
    rc = train.main(["--data", str(data_dir), str(data_dir), "--out", str(tmp_path), "--width", "0.35",
                     "--input", "64", "--epochs", "1", "--batch", "8", "--max-steps", "2", "--limit", "32",
                     "--seed", "0"])
    assert rc == 0
    log = json.loads((tmp_path / "ellipse_cnn.train.json").read_text())
    assert log["args"]["data"] == [str(data_dir)] * 2 and log["n_val"] == 2 * 3
