"""Export a trained ptzloc ellipse CNN to ONNX, fp32 and int8 (for the Rust detector).

    python models/train/export.py --ckpt models/ellipse_cnn.pt --calib DIR [--out models/]

writes, next to each other (stem = the checkpoint's):

- ``NAME.onnx``       fp32, legacy TorchScript exporter (dynamo=False), opset 13;
- ``NAME.int8.onnx``  static int8 (onnxruntime.quantization), calibrated on
  ``--calib-count`` (default 200) images of the synth folder ``--calib``,
  ``value_info`` stripped;
- ``NAME.export.json`` the tensor contract and the verification figures.

``--from-onnx FILE --out OUT`` works from an fp32 ONNX file alone (no checkpoint):
``OUT`` ending in ``.fp16.onnx`` gets the fp16 form, anything else the int8 QDQ form.
The fp16 form keeps the same float32 input and output: a Cast to half after the
input, the backbone's weights, biases and clip bounds in half, and a Cast back to
float before the final Gemm, which stays float32 with everything after it (as in
the int8 form, and for the same reason: the angle and the logit need float's range).

Tensor contract: input "input" float32 [1, 3, S, S] NCHW, RGB in [0, 1] made as
in dataset.INPUT_SPEC; output "output" float32 [1, 6] = [presence_logit, u/W,
v/H, a/W, b/W, phi/(pi/2)] as in model.py. The shape is fixed (no dynamic axes)
so the runtime can plan the graph once.

Quantisation: per-channel symmetric int8 weights, activations calibrated with
MinMax over the calibration images. Only the backbone is quantised: the final
Gemm and everything after it (sigmoids, atan2) stay float, because one int8
scale across logits and the angle vector would cost ~0.02 in normalised
position (about 9 px of a 448-px ROI). QDQ and QOperator formats can both be
produced (--format); the one named first is written as NAME.int8.onnx and the
others as NAME.int8.<format>.onnx.

Checks (raise if they fail): onnxruntime fp32 vs torch max |diff| <= 1e-4 (the
phi column compared modulo its period 2; the logit relative to max(1, |logit|)) on
the calibration images; int8 vs torch is reported (max and median per column,
position columns also in 448-px pixels), not asserted, except that its output
is finite and has shape [1, 6].
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import numpy_helper
import torch
from onnxruntime.quantization import (
    CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dataset import INPUT_SPEC, TARGET_SPEC, load_synth, to_input  # noqa: E402
from model import EllipseNet  # noqa: E402

OPSET = 13
FP32_TOL = 1e-4
COLUMNS = ["presence_logit", "u/W", "v/H", "a/W", "b/W", "phi/(pi/2)"]


class ExportError(RuntimeError):
    """An exported graph that does not match torch within the stated tolerance."""


def load_checkpoint(path: Path) -> tuple[EllipseNet, dict]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    net = EllipseNet(ckpt["width"], head=ckpt.get("head", "gap"), input_size=int(ckpt["input"]))
    net.load_state_dict(ckpt["state_dict"])
    net.eval()
    return net, ckpt


def export_fp32(net: EllipseNet, size: int, path: Path) -> None:
    dummy = torch.zeros(1, 3, size, size)
    kwargs = dict(input_names=["input"], output_names=["output"], opset_version=OPSET,
                  do_constant_folding=True)
    try:
        torch.onnx.export(net, (dummy,), str(path), dynamo=False, **kwargs)
    except TypeError:  # a torch without the dynamo argument only has the legacy exporter
        torch.onnx.export(net, (dummy,), str(path), **kwargs)
    onnx.checker.check_model(onnx.load(str(path)))


def session(path: Path, threads: int = 1) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def run_onnx(sess: ort.InferenceSession, x: np.ndarray) -> np.ndarray:
    return np.concatenate([sess.run(["output"], {"input": x[i:i + 1]})[0] for i in range(len(x))])


class _Reader(CalibrationDataReader):
    def __init__(self, x: np.ndarray):
        self.x = x
        self.i = 0

    def get_next(self):
        if self.i >= len(self.x):
            return None
        self.i += 1
        return {"input": self.x[self.i - 1:self.i]}

    def rewind(self):
        self.i = 0


def head_and_after(model: onnx.ModelProto) -> list[str]:
    """Names of the final Gemm and every node downstream of it (kept in float)."""
    gemms = [n for n in model.graph.node if n.op_type in ("Gemm", "MatMul")]
    if not gemms:
        raise ExportError("no Gemm/MatMul head found in the exported graph")
    tainted = set(gemms[-1].output)
    names = [gemms[-1].name]
    for node in model.graph.node:
        if any(i in tainted for i in node.input):
            tainted.update(node.output)
            names.append(node.name)
    return names


def quantise(fp32: Path, out: Path, calib: np.ndarray, fmt: str) -> None:
    pre = out.with_suffix(".pre.onnx")
    quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
    model = onnx.load(str(pre))
    for i, n in enumerate(model.graph.node):  # the exporter leaves some nodes unnamed
        if not n.name:
            n.name = f"node_{i}_{n.op_type}"
    onnx.save(model, str(pre))
    quantize_static(
        str(pre), str(out), _Reader(calib),
        quant_format=QuantFormat.QDQ if fmt == "qdq" else QuantFormat.QOperator,
        per_channel=True, weight_type=QuantType.QInt8,
        activation_type=QuantType.QInt8 if fmt == "qdq" else QuantType.QUInt8,
        calibrate_method=CalibrationMethod.MinMax,
        nodes_to_exclude=head_and_after(model),
    )
    pre.unlink()
    q = onnx.load(str(out))
    del q.graph.value_info[:]  # shape annotations are not needed and bloat the file
    onnx.save(q, str(out))


def to_fp16(fp32: Path, out: Path) -> None:
    """The backbone in half precision, the head and the graph's interface in float32."""
    model = onnx.load(str(fp32))
    g = model.graph
    for i, n in enumerate(g.node):
        if not n.name:
            n.name = f"node_{i}_{n.op_type}"
    head = set(head_and_after(model))
    # Constants the head alone reads (its slice bounds, gather indexes, the angle's offsets)
    # belong to the head.
    read_by_rest = {i for n in g.node if n.name not in head for i in n.input}
    for n in g.node:
        if n.op_type == "Constant" and not set(n.output) & read_by_rest:
            head.add(n.name)
    head_inputs = {i for n in g.node if n.name in head for i in n.input}
    backbone = [n for n in g.node if n.name not in head]
    # Tensors the backbone reads that are constants: to half (shape tensors of Slice etc. are
    # integers and stay as they are; only float32 values change).
    inits = {t.name: t for t in g.initializer}
    f16_consts = {i for n in backbone for i in n.input if i in inits}
    for name in f16_consts:
        t = inits[name]
        if t.data_type == onnx.TensorProto.FLOAT:
            t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(t).astype(np.float16), name))
    for n in backbone:
        if n.op_type == "Constant":
            v = n.attribute[0].t
            if v.data_type == onnx.TensorProto.FLOAT:
                n.attribute[0].t.CopyFrom(numpy_helper.from_array(
                    numpy_helper.to_array(v).astype(np.float16), v.name))
    # The float32 input feeds a Cast to half; the backbone's outputs that the head reads are cast
    # back to float.
    inp = g.input[0].name
    half_in = inp + "_fp16"
    for n in backbone:
        n.input[:] = [half_in if i == inp else i for i in n.input]
    casts_back = []
    produced = {o for n in backbone for o in n.output}
    for t in sorted(head_inputs & produced):
        back = t + "_fp32"
        casts_back.append(onnx.helper.make_node("Cast", [t], [back], to=onnx.TensorProto.FLOAT,
                                                name=f"cast_{t}_to_fp32"))
        for n in g.node:
            if n.name in head:
                n.input[:] = [back if i == t else i for i in n.input]
    cast_in = onnx.helper.make_node("Cast", [inp], [half_in], to=onnx.TensorProto.FLOAT16,
                                    name="cast_input_to_fp16")
    nodes = [cast_in] + backbone + casts_back + [n for n in g.node if n.name in head]
    del g.node[:]
    g.node.extend(nodes)
    del g.value_info[:]
    onnx.checker.check_model(model)
    onnx.save(model, str(out))


def fp16_onnx(fp32: Path, calib_dir: Path, out: Path, calib_count: int = 200) -> dict:
    """fp16 from an fp32 ONNX file: reports fp16 vs fp32 onnxruntime."""
    size = onnx.load(str(fp32)).graph.input[0].type.tensor_type.shape.dim[2].dim_value
    data = load_synth(calib_dir, size, limit=calib_count)
    x = to_input(data.images).numpy()
    ref = run_onnx(session(fp32), x)
    to_fp16(fp32, out)
    got = run_onnx(session(out), x)
    if got.shape != ref.shape or not np.isfinite(got).all():
        raise ExportError(f"{out}: output shape {got.shape} or non-finite values")
    return {"file": str(out), "input_size": size, "images": len(x), "vs_fp32": compare(ref, got),
            "bytes": out.stat().st_size}


def compare(ref: np.ndarray, got: np.ndarray) -> dict:
    diff = np.abs(ref - got)
    # phi/(pi/2) is pi-periodic in phi, i.e. 2-periodic here: +1 and -1 are the same angle.
    dphi = np.pi * (ref[:, 5] - got[:, 5])
    diff[:, 5] = np.abs(np.arctan2(np.sin(dphi), np.cos(dphi))) / np.pi
    res = {"max_abs": float(diff.max()),
           "per_column_max": dict(zip(COLUMNS, map(float, diff.max(0)))),
           "per_column_median": dict(zip(COLUMNS, map(float, np.median(diff, 0))))}
    # Tolerance measure: absolute on columns 1-5, relative (to max(1, |logit|)) on the logit,
    # whose magnitude grows with training while float32 keeps ~7 significant digits.
    scaled = diff.copy()
    scaled[:, 0] /= np.maximum(1.0, np.abs(ref[:, 0]))
    res["tolerance_ratio"] = float(scaled.max() / FP32_TOL)
    res["position_px448_max"] = float(diff[:, 1:5].max() * 448)
    res["position_px448_median"] = float(np.median(diff[:, 1:5]) * 448)
    # Presence decisions that flip between torch and onnx.
    res["presence_flips"] = int(((ref[:, 0] > 0) != (got[:, 0] > 0)).sum())
    return res


def export(ckpt_path: Path, calib_dir: Path, out_dir: Path | None = None,
           calib_count: int = 200, formats: tuple[str, ...] = ("qdq", "qoperator")) -> dict:
    torch.set_num_threads(2)
    net, ckpt = load_checkpoint(ckpt_path)
    size = int(ckpt["input"])
    out_dir = Path(out_dir) if out_dir else ckpt_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = ckpt_path.stem
    fp32 = out_dir / f"{stem}.onnx"
    export_fp32(net, size, fp32)

    data = load_synth(calib_dir, size, limit=calib_count)
    x = to_input(data.images).numpy()
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    got = run_onnx(session(fp32), x)
    fp32_check = compare(ref, got)
    if not fp32_check["tolerance_ratio"] <= 1.0:
        raise ExportError(f"{fp32}: onnxruntime differs from torch by {fp32_check['max_abs']:.2e} "
                          f"({fp32_check['tolerance_ratio']:.2f}x the allowed {FP32_TOL:.0e})")
    report = {
        "checkpoint": str(ckpt_path), "width": ckpt["width"], "head": ckpt.get("head", "gap"), "input_size": size, "opset": OPSET,
        "input": {"name": "input", "shape": [1, 3, size, size]} | INPUT_SPEC,
        "output": {"name": "output", "shape": [1, 6], "columns": COLUMNS,
                   "notes": "logit raw; u,v,a,b divided by the image side; phi/(pi/2) in (-1,1]"},
        "target_spec": TARGET_SPEC, "calibration": {"folder": str(calib_dir), "images": len(x)},
        "fp32": {"file": fp32.name, "tolerance": FP32_TOL, "vs_torch": fp32_check},
        "int8": {},
    }
    for k, fmt in enumerate(formats):
        if fmt not in ("qdq", "qoperator"):
            raise ValueError(f"--format {fmt!r}; allowed qdq, qoperator")
        path = out_dir / (f"{stem}.int8.onnx" if k == 0 else f"{stem}.int8.{fmt}.onnx")
        quantise(fp32, path, x, fmt)
        q = run_onnx(session(path), x)
        if q.shape != ref.shape or not np.isfinite(q).all():
            raise ExportError(f"{path}: output shape {q.shape} or non-finite values; expected {ref.shape}")
        report["int8"][fmt] = {"file": path.name, "vs_torch": compare(ref, q),
                               "bytes": path.stat().st_size}
    report["fp32"]["bytes"] = fp32.stat().st_size
    (out_dir / f"{stem}.export.json").write_text(json.dumps(report, indent=1))
    return report


def quantise_onnx(fp32: Path, calib_dir: Path, out: Path, calib_count: int = 200) -> dict:
    """int8 QDQ from an fp32 ONNX file alone (no checkpoint): for comparing a shipped model's
    int8 form on the target (`ptzloc bench --insn-count`). Reports int8 vs fp32 onnxruntime."""
    size = onnx.load(str(fp32)).graph.input[0].type.tensor_type.shape.dim[2].dim_value
    data = load_synth(calib_dir, size, limit=calib_count)
    x = to_input(data.images).numpy()
    ref = run_onnx(session(fp32), x)
    quantise(fp32, out, x, "qdq")
    got = run_onnx(session(out), x)
    if got.shape != ref.shape or not np.isfinite(got).all():
        raise ExportError(f"{out}: output shape {got.shape} or non-finite values")
    return {"file": str(out), "input_size": size, "images": len(x), "vs_fp32": compare(ref, got)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--from-onnx", type=Path, default=None,
                   help="only convert this fp32 ONNX file: to fp16 when --out ends in .fp16.onnx, "
                        "else to int8 QDQ (written to --out FILE)")
    p.add_argument("--ckpt", type=Path, help="checkpoint written by train.py")
    p.add_argument("--calib", required=True, type=Path, help="synth folder for calibration and checks")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: beside the checkpoint)")
    p.add_argument("--calib-count", type=int, default=200)
    p.add_argument("--format", nargs="+", default=["qdq", "qoperator"], choices=["qdq", "qoperator"],
                   help="int8 formats; the first is written as NAME.int8.onnx")
    a = p.parse_args(argv)
    if a.from_onnx is not None:
        if a.out is None:
            p.error("--from-onnx needs --out FILE.int8.onnx or FILE.fp16.onnx")
        if a.out.name.endswith(".fp16.onnx"):
            print(json.dumps(fp16_onnx(a.from_onnx, a.calib, a.out, a.calib_count), indent=1))
            return 0
        print(json.dumps(quantise_onnx(a.from_onnx, a.calib, a.out, a.calib_count), indent=1))
        return 0
    if a.ckpt is None:
        p.error("--ckpt is required (or --from-onnx)")
    rep = export(a.ckpt, a.calib, a.out, a.calib_count, tuple(a.format))
    print(json.dumps({"fp32": rep["fp32"]["vs_torch"]["max_abs"],
                      "int8": {k: v["vs_torch"] for k, v in rep["int8"].items()}}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
