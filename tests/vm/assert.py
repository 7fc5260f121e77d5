"""Asserts what tests/vm/init.sh printed on the VM's serial console.

usage: assert.py CONSOLE_LOG ACCEL VM_WALL_S PREP_S

Each check is one line `@@RESULT <name> rc=<status> <output>`; a check that never printed its
line (the VM crashed, hung or timed out) fails as missing. Prints one line per check and the
timings; exits 0 when all passed, 1 otherwise.
"""

import json
import re
import sys

# vivid's default test pattern ("Test Pattern" control, menu item 0: "75% Colorbar"): eight bars,
# left to right, at 75 % amplitude (191 of 255) in the RGB the driver converts from. Measured in
# 6.1's vivid: RGB3 gives them exactly; YUYV, UYVY and NV12 go through the driver's limited-range
# BT.601 encoding and ptzloc's decoding, within a few levels.
BARS = [
    ("white", (191, 191, 191)),
    ("yellow", (191, 191, 0)),
    ("cyan", (0, 191, 191)),
    ("green", (0, 191, 0)),
    ("magenta", (191, 0, 191)),
    ("red", (191, 0, 0)),
    ("blue", (0, 0, 191)),
    ("black", (0, 0, 0)),
]
# Far below the distance between bars (191), far above rounding in two conversions (about 2):
# swapped chroma, a wrong matrix or a shifted row all land well outside.
TOLERANCE = 12.0
FORMATS = ["YUYV", "UYVY", "NV12", "RGB3"]


def parse(text):
    results, logs, marks = {}, {}, {}
    for line in text.splitlines():
        line = line.rstrip("\r")
        m = re.search(r"@@RESULT (\S+) rc=(\d+) ?(.*)$", line)
        if m:
            results[m.group(1)] = (int(m.group(2)), m.group(3).strip())
            continue
        m = re.search(r"@@LOG (\S+) (.*)$", line)
        if m:
            logs.setdefault(m.group(1), []).append(m.group(2))
            continue
        m = re.search(r"@@(BOOTED|CHECKS-START|CHECKS-END|DONE) ?(\S*)", line)
        if m:
            marks[m.group(1)] = m.group(2)
    return results, logs, marks


def secs(x):
    return "never" if x is None else f"{x:.2f} s"


def check_json(out):
    try:
        return json.loads(out)
    except ValueError:
        return None


def main():
    log_path, accel, vm_wall, prep = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
    text = open(log_path, encoding="utf-8", errors="replace").read()
    results, logs, marks = parse(text)
    failed = []

    def verdict(name, ok, detail):
        print(f"vm: {'PASS' if ok else 'FAIL'} {name}: {detail}")
        if not ok:
            failed.append(name)
            for line in logs.get(name, [])[-15:]:
                print(f"vm:     | {line}")

    def result(name):
        if name not in results:
            verdict(name, False, "no result on the console (crash, hang or timeout)")
            return None, None
        rc, out = results[name]
        return rc, out

    for name, (rc, out) in sorted(results.items()):
        if name.startswith("insmod-"):
            verdict(name, False, "insmod failed")
    rc, out = result("video0")
    if rc is not None:
        verdict("video0", rc == 0 and "vivid" in out, f"/dev/video0 is {out!r}")

    for f in FORMATS:
        name = f"format-{f}"
        rc, out = result(name)
        if rc is None:
            continue
        r = check_json(out)
        if r is None:
            verdict(name, False, f"rc={rc}, not JSON: {out[:200]!r}")
            continue
        bad = []
        if rc != 0 or r["failures"]:
            bad.append(f"rc={rc} {r['failures']}")
        if r.get("format") != f:
            bad.append(f"negotiated {r.get('format')}")
        if (r.get("width"), r.get("height")) != (640, 480):
            bad.append(f"size {r.get('width')}x{r.get('height')}")
        if len(r.get("bars", [])) != len(BARS):
            bad.append(f"{len(r.get('bars', []))} bars measured")
        worst = 0.0
        for (colour, want), got in zip(BARS, r.get("bars", [])):
            err = max(abs(g - w) for g, w in zip(got, want))
            worst = max(worst, err)
            if err > TOLERANCE:
                bad.append(f"{colour} bar is {[round(g) for g in got]}, want {list(want)}")
        detail = (
            f"{r.get('format')} {r.get('width')}x{r.get('height')} stride {r.get('stride')} "
            f"{r.get('fps')} fps {r.get('matrix')}, {r.get('frames')} frames, "
            f"bars within {worst:.1f} of 75% colour bars (tolerance {TOLERANCE})"
        )
        verdict(name, not bad, "; ".join(bad) if bad else detail)

    rc, out = result("stall")
    if rc is not None:
        r = check_json(out) or {}
        s = r.get("stall") or {}
        ok = rc == 0 and not r.get("failures") and s.get("timeouts", 0) > 0 and s.get("reopens") == 0
        verdict(
            "stall",
            ok,
            f"rc={rc}, {s.get('timeouts')} timeouts, {s.get('reopens')} reopens, "
            f"{s.get('frames_after')} frames after {r.get('failures') or ''}",
        )

    rc, out = result("unplug")
    if rc is not None:
        r = check_json(out) or {}
        u = r.get("unplug") or {}
        ok = (
            rc == 0
            and not r.get("failures")
            and u.get("error")
            and u.get("reopens", 0) >= 1
            and u.get("frames_after", 0) >= 3
        )
        verdict(
            "unplug",
            ok,
            f"rc={rc}, lost after {secs(u.get('lost_after_s'))} with {u.get('error')!r}, "
            f"frames again {secs(u.get('reopened_after_s'))} after the disconnect, "
            f"{u.get('reopens')} reopens; {u.get('status_after')} {r.get('failures') or ''}",
        )

    rc, out = result("run")
    if rc is not None:
        lines = logs.get("run", [])
        ready = next((l for l in lines if re.search(r"ready [0-9.]+ s after start", l)), None)
        first = next((l for l in lines if "first frame processed" in l), None)
        stopped = next((l for l in lines if re.search(r"stopped in [0-9.]+ s: \d+ frames", l)), None)
        frames = int(re.search(r"stopped in [0-9.]+ s: (\d+) frames", stopped).group(1)) if stopped else 0
        crashed = [l for l in lines if "panicked" in l]
        ok = rc == 0 and ready and first and stopped and frames > 0 and not crashed
        verdict(
            "run",
            ok,
            f"exit {rc} after SIGTERM; ready: {bool(ready)}; first frame: {bool(first)}; "
            f"{stopped.split('] ')[-1] if stopped else 'no stop line'}",
        )

    booted = marks.get("BOOTED")
    start, end = marks.get("CHECKS-START"), marks.get("CHECKS-END")
    timing = f"vm: timing ({accel}): preparation {prep} s, VM wall {vm_wall:.0f} s"
    if booted:
        timing += f", boot to /init {float(booted):.1f} s"
    if start and end:
        timing += f", modules {float(start) - float(booted or 0):.1f} s, checks {float(end) - float(start):.1f} s"
    print(timing)
    if "DONE" not in marks:
        print("vm: FAIL the VM did not reach the end of its checks")
        failed.append("done")
    if failed:
        print(f"vm: {len(failed)} check(s) failed: {', '.join(failed)}")
        return 1
    print("vm: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
