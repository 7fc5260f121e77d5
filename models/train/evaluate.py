"""Evaluate exported ptzloc ellipse CNNs on a held-out synth folder.

    python models/train/evaluate.py --data HELDOUT_DIR --onnx models/ellipse_cnn.onnx \
        models/ellipse_cnn.int8.onnx [--json report.json]

For each ONNX file (run by onnxruntime on the CPU, one intra-op thread, one
image per call — the way the Rust detector runs a ROI): presence rate (share
of ring images called present, logit > 0), false-positive rate (share of
ring-free images called present), presence accuracy, median / mean centre and
a errors and median b error on ring images in pixels of a 448-px ROI, median
phi error in degrees on non-circular rings, and latency per image (median and
90th percentile over --repeat calls after a warm-up) in milliseconds.
Images are prepared exactly as dataset.INPUT_SPEC says.

With ``--ptzloc BIN`` it also runs the product's detector (``ptzloc detect --json``, tract, the
Rust resize, with and without the sub-pixel refinement) on the same images, once per ONNX file,
and reports the same metrics: the figures of the shipped pipeline rather than of the network.
Use a held-out set made with ``--size 448`` for that, so the images are ROIs of the real size.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dataset import load_synth, parse_label, to_input  # noqa: E402
from train import metrics  # noqa: E402


def input_size(sess: ort.InferenceSession) -> int:
    shape = sess.get_inputs()[0].shape
    if len(shape) != 4 or shape[0] != 1 or shape[1] != 3 or shape[2] != shape[3]:
        raise ValueError(f"input shape {shape}; expected [1, 3, S, S]")
    return int(shape[2])


def latency_ms(sess: ort.InferenceSession, x: np.ndarray, repeat: int) -> dict:
    for i in range(10):
        sess.run(["output"], {"input": x[i % len(x):i % len(x) + 1]})
    times = []
    for i in range(repeat):
        xi = x[i % len(x):i % len(x) + 1]
        t = time.perf_counter()
        sess.run(["output"], {"input": xi})
        times.append((time.perf_counter() - t) * 1e3)
    return {"median_ms": float(np.median(times)), "p90_ms": float(np.percentile(times, 90)),
            "threads": 1, "repeat": repeat}


def evaluate(data_dir: Path, onnx_files: list[Path], repeat: int = 200, limit: int | None = None) -> dict:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    cache: dict[int, tuple] = {}
    report = {"data": str(data_dir), "models": {}}
    for path in onnx_files:
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        size = input_size(sess)
        if size not in cache:
            data = load_synth(data_dir, size, limit=limit)
            cache[size] = (to_input(data.images).numpy(), data.targets)
        x, targets = cache[size]
        out = np.concatenate([sess.run(["output"], {"input": x[i:i + 1]})[0] for i in range(len(x))])
        m = metrics(torch.from_numpy(out), targets)
        m["presence_rate"] = m.pop("true_positive_rate")
        report["models"][path.name] = m | {"images": len(x), "input_size": size,
                                           "latency": latency_ms(sess, x, repeat)}
    return report


def evaluate_ptzloc(data_dir: Path, onnx_files: list[Path], ptzloc: Path, limit: int | None = None) -> dict:
    """Runs ``ptzloc detect --detector cnn --json`` as shipped (refinement and assist), with
    ``--no-assist`` and with ``--no-refine`` (the CNN alone), and scores each; "confirmed" scores
    the shipped run counting only the ellipses the LED pixels confirmed (its ``stage``)."""
    rows = [json.loads(line) for line in (data_dir / "labels.jsonl").read_text().splitlines() if line.strip()]
    rows = rows[:limit] if limit else rows
    files = [str(data_dir / r["file"]) for r in rows]
    from PIL import Image
    with Image.open(files[0]) as im:
        side = float(im.width)
    target = torch.tensor([parse_label(r, f"{data_dir / 'labels.jsonl'}:{n}", side)
                           for n, r in enumerate(rows, 1)])
    report = {}
    for path in onnx_files:
        for variant, flags in (("refined + assist", []), ("refined", ["--no-assist"]),
                               ("cnn only", ["--no-refine"])):
            cmd = [str(ptzloc), "detect", "--detector", "cnn", "--model", str(path), "--json"]
            cmd += flags
            out = []
            key = f"{path.name} ({variant})"
            try:
                for k in range(0, len(files), 200):  # keep the command line short
                    res = subprocess.run(cmd + files[k:k + 200], capture_output=True, text=True, check=True)
                    out += [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
            except subprocess.CalledProcessError as e:
                report[key] = {"error": (e.stderr or "").strip().splitlines()[-1:]}
                break
            pred = torch.tensor([[1.0, o["u"] / side, o["v"] / side, o["a"] / side, o["b"] / side,
                                  o["phi"] / (np.pi / 2)] if o["present"] else [-1.0] + [0.0] * 5
                                 for o in out])
            m = metrics(pred, target)
            m["presence_rate"] = m.pop("true_positive_rate")
            report[key] = m | {"images": len(out)}
            if not flags:
                # What a search may lock on: only an ellipse the LED pixels confirm (refined or
                # assisted), as `[controller] acquire_needs_fit` asks. Only the presence changes;
                # the ellipses, and so the medians, are the shipped run's.
                ok = torch.tensor([o["present"] and o.get("stage") in ("refined", "assisted", "beads") for o in out])
                conf = pred.clone()
                conf[~ok, 0] = -1.0
                m = metrics(conf, target)
                m["presence_rate"] = m.pop("true_positive_rate")
                report[f"{path.name} (confirmed)"] = m | {"images": len(out)}
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, help="held-out folder written by `ptzloc synth`")
    p.add_argument("--onnx", required=True, type=Path, nargs="+", help="one or more .onnx files")
    p.add_argument("--repeat", type=int, default=200, help="timed calls per model")
    p.add_argument("--limit", type=int, default=None, help="use only the first N rows")
    p.add_argument("--json", type=Path, default=None, help="also write the report here")
    p.add_argument("--ptzloc", type=Path, default=None,
                   help="also score the product's detector: the ptzloc binary to run")
    a = p.parse_args(argv)
    rep = evaluate(a.data, a.onnx, a.repeat, a.limit)
    if a.ptzloc:
        rep["ptzloc_detect"] = evaluate_ptzloc(a.data, a.onnx, a.ptzloc, a.limit)
    text = json.dumps(rep, indent=1)
    print(text)
    if a.json:
        a.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
