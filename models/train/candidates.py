"""Export width x input-size candidates with untrained weights, for latency measurement only.

    python models/train/candidates.py --calib DIR --out OUT [--spec 0.5:128:spatial ...]
    ptzloc bench --model OUT/w0.5_s128_spatial.onnx --model OUT/w0.5_s128_spatial.int8.onnx ...

Latency depends on the graph, not on the weights, so the cost of a candidate can be measured
before (or instead of) training it. Each spec is WIDTH:INPUT:HEAD; every candidate is exported as
fp32 and int8 (QDQ) by export.py, with the same checks against torch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from export import export  # noqa: E402
from model import EllipseNet  # noqa: E402

DEFAULT_SPECS = ["0.35:96:spatial", "0.5:128:spatial", "0.5:128:gap", "0.75:160:spatial", "1.0:224:spatial"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calib", required=True, type=Path, help="synth folder (calibration and checks)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument(
        "--spec",
        nargs="+",
        action="extend",
        help=f"WIDTH:INPUT:HEAD, e.g. 0.5:128:spatial; repeatable (default: {' '.join(DEFAULT_SPECS)})",
    )
    a = p.parse_args(argv)
    a.spec = a.spec or list(DEFAULT_SPECS)
    a.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    for spec in a.spec:
        try:
            w, s, head = spec.split(":")
            width, size = float(w), int(s)
        except ValueError:
            p.error(f"--spec {spec!r}; expected WIDTH:INPUT:HEAD such as 0.5:128:spatial")
        net = EllipseNet(width, head=head, input_size=size).eval()
        ckpt = a.out / f"w{width}_s{size}_{head}.pt"
        torch.save({"state_dict": net.state_dict(), "width": width, "input": size, "head": head}, ckpt)
        rep = export(ckpt, a.calib, a.out, calib_count=32, formats=("qdq",))
        params = sum(t.numel() for t in net.parameters())
        print(f"{ckpt.stem}: {params / 1e6:.2f} M parameters, fp32 {rep['fp32']['bytes'] / 1024:.0f} KiB, "
              f"int8 {rep['int8']['qdq']['bytes'] / 1024:.0f} KiB", flush=True)
        ckpt.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
