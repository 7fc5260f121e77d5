"""A third-party VISCA-over-IP client (PyPI `visca-over-ip`) drives `ptzloc emulate-camera`, to show
the emulator speaks the protocol real controllers speak, not only ptzloc's own dialect; `ptzloc ptz`
reads the same camera back.

Run: PTZLOC_BIN=target/debug/ptzloc python -m pytest tests/python

The library binds its inquiry socket to the camera's port on all addresses, so the emulator listens
on 127.0.0.2 (a loopback address of its own) with SO_REUSEADDR.
"""

import json
import os
import socket
import subprocess
import time

import pytest

visca_over_ip = pytest.importorskip("visca_over_ip")

BIN = os.environ.get("PTZLOC_BIN", "target/debug/ptzloc")
# 51.2 counts per degree, pan counts growing to the right (ptzloc's Sony-style VISCA defaults).
COUNTS_PER_DEG = 51.2


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def camera():
    port = free_port()
    proc = subprocess.Popen(
        [BIN, "emulate-camera", "--protocol", "visca-udp", "--listen", f"127.0.0.2:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    url = proc.stdout.readline().strip()
    assert url == f"visca-udp://127.0.0.2:{port}", proc.stderr.read()
    cam = visca_over_ip.Camera("127.0.0.2", port)
    try:
        yield cam, url
    finally:
        cam.close_connection()
        proc.terminate()
        proc.wait(timeout=5)


def wait_for(f, timeout=8.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = f()
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError("condition not reached")


def ptz_query(url):
    out = subprocess.run(
        [BIN, "ptz", "--camera", url, "query", "--json"],
        capture_output=True, text=True, check=True, timeout=20,
    )
    return json.loads(out.stdout)


def test_library_moves_zooms_and_reads_back(camera):
    cam, url = camera
    # 10 degrees to the left (VISCA pan counts grow to the right) and 5 up, at full speed.
    pan, tilt = -512, 256
    cam.pantilt(24, 23, pan_position=pan, tilt_position=tilt)
    wait_for(lambda: cam.get_pantilt_position() == (pan, tilt))
    q = ptz_query(url)
    assert abs(q["pan_deg"] - 10.0) < 0.05, q
    assert abs(q["tilt_deg"] - 5.0) < 0.05, q
    assert q["protocol"] == "visca-udp"

    # Zoom direct to half the optical range: 8 states over 0..4000h put 2000h at state 3.5.
    cam.zoom_to(0.5)
    wait_for(lambda: cam.get_zoom_position() == 0x2000)
    assert abs(ptz_query(url)["zoom_pos"] - 3.5) < 0.01

    # Pan-tiltDrive: the library's negative speed sends direction 01 (left), so counts fall.
    cam.pantilt(-5, 0)
    time.sleep(0.6)
    cam.pantilt(0, 0)
    time.sleep(0.3)
    p2, t2 = cam.get_pantilt_position()
    assert p2 < pan - 0.5 * COUNTS_PER_DEG, (p2, pan)
    assert t2 == tilt

    # Home returns to 0, 0.
    cam.pantilt_home()
    wait_for(lambda: cam.get_pantilt_position() == (0, 0))
