"""The service's status page as a person's browser shows it: /health, /state and /frame.jpg over
plain HTTP, then headless Chromium (Debian's `chromium`) loads the page, runs its JavaScript and
dumps the DOM, which must show the latest frame at its natural size and the lock state.

Run: PTZLOC_BIN=target/debug/ptzloc python -m pytest -s tests/python/test_status_page.py
"""

import json
import os
import shutil
import struct
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import pytest

from conftest import base_config, free_tcp_port

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium or chromium-browser on PATH")

FRAME_W, FRAME_H = 1920, 1080  # the simulator's frames
SPANS = ("position", "lock", "fps", "zoom", "health", "age", "frames", "local", "messages", "frameinfo")


def http_get(url, timeout=5.0):
    """(status, content type, body); an HTTP error status is returned, not raised."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type", ""), e.read()


def poll(svc, f, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        svc.assert_running()
        try:
            v = f()
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            v = None
        if v:
            return v, time.monotonic() - t0
        time.sleep(0.2)
    raise AssertionError(f"{what}: not within {timeout} s\n" + svc.describe())


def jpeg_size(data):
    """(width, height) from a JPEG's start-of-frame segment."""
    assert data[:2] == b"\xff\xd8", data[:4]
    i = 2
    while i + 4 <= len(data):
        assert data[i] == 0xFF, f"JPEG marker expected at {i}"
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    raise AssertionError("no start-of-frame segment in the JPEG")


class DomReader(HTMLParser):
    """The attributes of <img id="frame"> and the text inside each <span id=...> of interest."""

    def __init__(self):
        super().__init__()
        self.img = None
        self.spans = {}
        self._open = []  # [id or None] per open span

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img" and a.get("id") == "frame":
            self.img = a
        elif tag in ("span", "pre"):
            sid = a.get("id")
            if sid in SPANS:
                self.spans.setdefault(sid, "")
            self._open.append(sid if sid in SPANS else None)

    def handle_endtag(self, tag):
        if tag in ("span", "pre") and self._open:
            self._open.pop()

    def handle_data(self, data):
        for sid in self._open:
            if sid:
                self.spans[sid] += data


def chromium(url, budget_ms, timeout, *what):
    """Headless Chromium on `url` with `what` (--dump-dom or --screenshot=PATH); (stdout, seconds)."""
    with tempfile.TemporaryDirectory(prefix="ptzloc-chromium-") as profile:
        cmd = [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}",
            "--window-size=1280,1700", "--hide-scrollbars", *what, url,
        ]
        t0 = time.monotonic()
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        took = time.monotonic() - t0
    assert out.returncode == 0, f"chromium exit {out.returncode}\n{out.stderr[-3000:]}"
    return out.stdout, took


def dump_dom(url, budget_ms=6000, timeout=60):
    """Headless Chromium loads `url`, lets its scripts run for `budget_ms` of virtual time (timers
    run ahead while the network is idle: 6 s of page time took about 1 s here) and prints the DOM.
    Plain --headless is the new headless mode (Debian 12's Chromium 156); --no-sandbox because CI
    runs as root, where Chromium refuses to start without it; a throwaway profile per run."""
    return chromium(url, budget_ms, timeout, "--dump-dom")


def test_status_page_in_headless_chromium(tmp_path, start_service):
    port = free_tcp_port()
    base = f"http://127.0.0.1:{port}"
    cfg = base_config(tmp_path)
    cfg["status"] = {"listen": f"127.0.0.1:{port}"}
    svc = start_service(cfg)

    _, health_s = poll(svc, lambda: http_get(base + "/health")[0] == 200, 15.0, "/health 200")

    def state_with_estimate():
        status, ctype, body = http_get(base + "/state")
        assert status == 200, (status, body[:300])
        assert ctype.startswith("application/json"), ctype
        st = json.loads(body)
        return st if st.get("estimate") is not None else None

    state, estimate_s = poll(svc, state_with_estimate, 15.0, "/state with an estimate")
    assert set(state) >= {"service", "estimate"}, sorted(state)
    service = state["service"]
    for key, kind in (("fps", (int, float)), ("lock", str), ("frames", int), ("stages", dict),
                      ("healthy", bool)):
        assert isinstance(service.get(key), kind), (key, service.get(key))
    assert service["healthy"] is True, service
    assert service["frames"] > 0, service
    est = state["estimate"]
    for key in ("time_usec", "frame_index", "lock", "x_m", "y_m", "z_m", "local", "quality"):
        assert key in est, (key, sorted(est))

    t0 = time.monotonic()
    status, ctype, jpeg = http_get(base + "/frame.jpg")
    frame_s = time.monotonic() - t0
    assert status == 200, (status, jpeg[:200])
    assert ctype.startswith("image/jpeg"), ctype
    assert jpeg[:2] == b"\xff\xd8", jpeg[:4]
    assert jpeg_size(jpeg) == (FRAME_W, FRAME_H), jpeg_size(jpeg)

    dom, chromium_s = dump_dom(base + "/")
    svc.assert_running()
    stop_s = svc.stop_cleanly()

    page = DomReader()
    page.feed(dom)
    assert page.img is not None, 'no <img id="frame"> in the DOM\n' + dom[:3000]
    assert page.img.get("data-loaded") == "1", (page.img, "the frame never loaded in the page")
    assert page.img.get("data-width") == str(FRAME_W), page.img
    assert page.img.get("data-height") == str(FRAME_H), page.img
    # The frame comes by fetch() with its own index and lock (the lock shown is that frame's).
    assert (page.img.get("data-index") or "").isdigit(), page.img
    missing = [s for s in SPANS if s not in page.spans]
    assert not missing, (f"no span id={missing}", dom[:3000])
    assert page.spans["lock"].strip(), ("the lock span is empty", page.spans)

    print(
        f"\n/health 200 after {health_s:.2f} s; /state with an estimate {estimate_s:.2f} s later"
        f" (lock {service['lock']!r}, {service['fps']:.1f} fps, {service['frames']} frames);"
        f" /frame.jpg {len(jpeg) / 1024:.0f} KiB in {frame_s * 1000:.0f} ms;"
        f" chromium --dump-dom {chromium_s:.1f} s; SIGTERM → exit in {stop_s:.2f} s"
    )
    print("page:", {k: v.strip() for k, v in page.spans.items()},
          {k: v for k, v in page.img.items() if k.startswith("data-")})


def test_status_page_while_locked_searching_and_falling_behind(tmp_path, start_service):
    """Three states of one run, each read from the DOM and saved as a screenshot (to
    $PTZLOC_SCREENSHOTS, else the test's folder): locked; searching after the ring went out of
    sight (the last position marked stale); falling behind while the detect stage hangs (the
    degraded state on the page and in /health)."""
    port = free_tcp_port()
    base = f"http://127.0.0.1:{port}"
    shots = Path(os.environ.get("PTZLOC_SCREENSHOTS") or tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    cfg = base_config(tmp_path)
    cfg["status"] = {"listen": f"127.0.0.1:{port}"}
    # 720p frames: rendering 1080p beside Chromium on two cores would itself make the
    # service fall behind, and this test wants that only while the detect stage hangs.
    cfg["source"].update({"width": 1280, "height": 720})
    cfg["source.faults"] = {
        "marker_hidden_s": [12.0, 8.0],
        "hang_stage": "detect",
        "hang_s": [26.0, 8.0],
    }
    # Long enough a stall timeout that the hang is not a stall: only falling behind.
    cfg["service"] = {"stall_timeout_s": 60.0, "behind_window_s": 3.0}
    svc = start_service(cfg)

    def state():
        status, _, body = http_get(base + "/state")
        return json.loads(body) if status == 200 else None

    def page(name, want):
        """Loads the page until `want(spans)` holds; the DOM and the screenshot come from one
        Chromium run, so the picture shows the state the assertions read."""
        t0 = time.monotonic()
        path = shots / f"status-{name}.png"
        while True:
            svc.assert_running()
            dom, _ = chromium(base + "/", 2500, 60, "--dump-dom", f"--screenshot={path}")
            reader = DomReader()
            reader.feed(dom)
            spans = {k: v.strip() for k, v in reader.spans.items()}
            if want(spans):
                break
            assert time.monotonic() - t0 < 40, (name, spans, svc.log_text(1500))
        assert path.stat().st_size > 10_000, path
        print(f"\n{name}: {path} ({path.stat().st_size / 1024:.0f} KiB); page {spans}")
        return spans

    poll(svc, lambda: (state() or {}).get("estimate") is not None, 20.0, "an estimate")
    # The frame's lock (with its JPEG) and the state's (with /state) come by two requests: wait
    # for a page on which both agree.
    locked = page("locked", lambda s: s.get("lock") == "locked" and "stale" not in s.get("age", "stale"))
    assert "N " in locked["local"] and " E " in locked["local"] and " D " in locked["local"], locked

    poll(svc, lambda: (state() or {}).get("service", {}).get("lock") == "searching", 30.0,
         "searching once the ring is out of sight")
    searching = page("searching", lambda s: s.get("lock") == "searching" and "stale" in s.get("age", ""))
    assert "marker lost" in searching["messages"], searching

    _, behind_s = poll(svc, lambda: (state() or {}).get("service", {}).get("degraded"), 45.0,
                       "the degraded state while detect hangs")
    status, _, body = http_get(base + "/health")
    assert status == 503 and body.startswith(b"degraded: falling behind"), (status, body)
    behind = page("falling-behind", lambda s: s.get("health", "").startswith("degraded"))
    assert "skipped" in behind["health"], behind
    stop_s = svc.stop_cleanly()
    print(f"degraded {behind_s:.1f} s after searching was seen; /health: {body.decode().strip()!r};"
          f" SIGTERM → exit in {stop_s:.2f} s")
