#!/usr/bin/env bash
# The box's architecture on this x86 machine: cross build with Debian's toolchain, the tests under
# qemu-aarch64, a simulator run compared with the x86 binary, the stripped size, the .deb.
# From a fresh machine: installs gcc-aarch64-linux-gnu, libc6-dev-arm64-cross, qemu-user,
# libclang-dev (bindgen for the v4l crate) and the rustup target when missing.
#
#   .ci/aarch64.sh [X86_BINARY]     (default target/debug/ptzloc; built if missing)
#   PTZLOC_PYTHON=venv/bin/python   also counts the int8 form of the model (needs models/train's
#                                   requirements: onnxruntime's quantiser)
set -euo pipefail
cd "$(dirname "$0")/.."
T=aarch64-unknown-linux-gnu
SECONDS=0
say() { printf '\n--- aarch64: %s (t=%ss)\n' "$1" "$SECONDS"; }

need=()
command -v aarch64-linux-gnu-gcc >/dev/null || need+=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
command -v qemu-aarch64 >/dev/null || need+=(qemu-user)
ls /usr/lib/llvm-*/lib/libclang.so* >/dev/null 2>&1 || need+=(libclang-dev)
if [ ${#need[@]} -gt 0 ]; then
  sudo_=""; [ "$(id -u)" -ne 0 ] && sudo_="sudo"
  $sudo_ apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
rustup target add "$T" >/dev/null 2>&1
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
# No debug information in CI's cross build (the release profile keeps line tables for profiling on
# the box): nothing here reads it, and tract's generics make it a large part of the build and link.
export CARGO_PROFILE_RELEASE_DEBUG=0

say "release build with V4L2 (linker and runner from .cargo/config.toml)"
cargo build -q --release --features v4l2 --target "$T"
bin="target/$T/release/ptzloc"
file "$bin" 2>/dev/null | grep -q 'ARM aarch64' || readelf -h "$bin" | grep -q AArch64
stripped=$(mktemp)
aarch64-linux-gnu-strip -o "$stripped" "$bin"
model_kib=$(( $(stat -c %s models/ellipse_cnn.onnx) / 1024 ))
echo "aarch64 release binary: $(( $(stat -c %s "$stripped") / 1024 )) KiB stripped (model beside it: $model_kib KiB)"
rm -f "$stripped"

say "tests under qemu-aarch64 (the runner in .cargo/config.toml)"
# The library's unit tests and the integration tests that check numbers (ellipse fit against
# OpenCV, Butterworth against scipy, the CNN in tract against onnxruntime's golden outputs, the
# command line, capture conversion). Left out, as timing-bound under emulation: tests/sim.rs and
# tests/ptz.rs (closed loops on loopback sockets with wall-clock timeouts) and tests/service.rs
# (real-time rendering); they run natively in the main test step. Also left out: the calibration's
# image matching on rendered frames (calibrate::tests::the_lens…, 6 s natively, minutes emulated),
# arithmetic the simulator comparison below already holds to x86's.
PTZLOC_TEST_RUNNER="qemu-aarch64 -L /usr/aarch64-linux-gnu" \
  cargo test -q --release --features v4l2 --target "$T" --lib \
  --test ellipse_fit --test butterworth --test cnn --test golden --test cli --test capture \
  -- --skip calibrate::tests::the_lens_comes_back_from_small_moves

say "the same simulator run on aarch64 and x86"
x86=${1:-target/debug/ptzloc}
[ -x "$x86" ] || cargo build -q
# The traditional detector: its counts must agree exactly; the CNN's floats differ between
# tract's aarch64 and x86 kernels (the golden test above holds them to onnxruntime's).
run_sim() { "$@" sim --detector traditional --frames 50 --seed 3 --json -q; }
a=$(mktemp); b=$(mktemp)
run_sim qemu-aarch64 -L /usr/aarch64-linux-gnu "$bin" > "$a"
run_sim "$x86" > "$b"
python3 - "$a" "$b" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
def leaves(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            if k != "timing":           # wall-clock figures differ by design
                yield from leaves(v, f"{path}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, x
la, lb = dict(leaves(a)), dict(leaves(b))
assert la.keys() == lb.keys(), set(la) ^ set(lb)
worst, n, exact = 0.0, 0, 0
for k, va in la.items():
    vb = lb[k]
    if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and not isinstance(va, bool):
        n += 1
        if isinstance(va, int) and isinstance(vb, int):
            assert va == vb, f"{k}: {va} (aarch64) vs {vb} (x86): counts must agree"
        d = abs(va - vb) / max(1e-9, abs(va), abs(vb))
        exact += d == 0
        worst = max(worst, d)
    else:
        assert va == vb, f"{k}: {va!r} vs {vb!r}"
# Tolerance: floating point may differ in the last bits (libm), the tracking may not.
assert worst < 1e-6, f"largest relative difference {worst:.3g}"
print(f"aarch64 vs x86: {n} numbers, {exact} identical, largest relative difference {worst:.2g} (tolerance 1e-6); counts identical")
PY
rm -f "$a" "$b"

say "instructions per frame of the whole loop on aarch64, per CPU model (qemu plugin tools/qemu-insn)"
cargo build -q --release --manifest-path tools/qemu-insn/Cargo.toml
models=(--model models/ellipse_cnn.onnx)
# The int8 form of the shipped model, when the training environment is at hand ($PTZLOC_PYTHON).
if [ -n "${PTZLOC_PYTHON:-}" ]; then
  q=$(mktemp -d)
  "$x86" synth --out "$q/calib" --count 200 --seed 5 -q
  "$PTZLOC_PYTHON" models/train/export.py --from-onnx models/ellipse_cnn.onnx --calib "$q/calib" \
    --out "$q/ellipse_cnn.int8.onnx" >/dev/null
  models+=(--model "$q/ellipse_cnn.int8.onnx")
fi
"$x86" bench --insn-count "$bin" "${models[@]}" --frames 48 2>/dev/null
if [ -n "${q:-}" ]; then rm -rf "$q"; fi

say "Debian package"
deb=$(packaging/build-deb.sh "$T")
packaging/test-deb.sh "$deb"
say "done"
