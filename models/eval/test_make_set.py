"""The evaluation set's truth and file reading, without POV-Ray: the conic through a projected
circle, the labels' geometry, and the Radiance reader on bytes written here by hand."""
import math
import random

import numpy as np
import pytest

import make_set as m


def test_a_circle_on_the_optical_axis_projects_to_the_pinhole_ellipse():
    # A circle of radius R = 0.15 m at Z = 20 m, its normal tilted 60° from the line of sight:
    # semi-axes f·R/Z and about f·R·cos(60°)/Z, and the ellipse's centre moved towards the near
    # side by perspective, f·R²·sinθ·cosθ/(Z² − R²·sin²θ) (0.097 px here), to 1e-4 px.
    f, w, h = 4000.0, 448, 448
    th = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    tilt = math.radians(60)
    pts = np.stack([0.15 * np.cos(th), 0.15 * np.sin(th) * math.cos(tilt), 20.0 + 0.15 * np.sin(th) * math.sin(tilt)], axis=1)
    u, v, a, b, phi = m.conic_to_ellipse(m.project(pts, f, w, h))
    shift = f * 0.15 ** 2 * math.sin(tilt) * math.cos(tilt) / (20.0 ** 2 - 0.15 ** 2 * math.sin(tilt) ** 2)
    assert abs(u - 224) < 1e-4 and abs(v - 224 - shift) < 1e-4
    assert a == pytest.approx(f * 0.15 / 20, rel=1e-3)
    assert b == pytest.approx(f * 0.15 * 0.5 / 20, rel=2e-3)
    assert abs(phi) < 1e-6  # the major axis along u


def test_labels_hold_the_drawn_ring_where_it_was_put():
    # Every ring's label is centred within a tenth of a semi-axis of where the draw put the ring's
    # centre (the projected centre is not the ellipse's, but close), a ≥ b, φ folded, and the
    # elevation in its bin within the drone's ±15° of attitude and the ROI's off-axis angle.
    for p in m.plan(3, 60, 448, 448)[:40]:
        t = m.truth(p)
        assert math.hypot(t["u"] - p["u0"], t["v"] - p["v0"]) < 0.1 * t["a"] + 0.5
        assert t["a"] >= t["b"] > 0 and -math.pi / 2 < t["phi"] <= math.pi / 2
        lo, hi = [(10, 30), (30, 60), (60, 90)][p["index"] % 3]
        assert lo - 25 <= t["elevation_deg"] <= hi + 25
        assert t["range_m"] == pytest.approx(p["rho"], rel=1e-9)


def rgbe(value):
    """One pixel of Radiance's shared-exponent format."""
    mant, e = math.frexp(max(value))
    return [int(c / 2 ** e * 256) for c in value] + [e + 128]


def test_the_radiance_reader_decodes_run_length_and_flat_scanlines(tmp_path):
    w, h = 9, 2
    row0 = [rgbe([0.5, 0.25, 2.0])] * 5 + [rgbe([1.0, 1.0, 1.0])] * 4
    row1 = [rgbe([0.125 * (i + 1), 0.0, 0.0]) if i else [0, 0, 0, 0] for i in range(w)]
    body = bytearray()
    # Scanline 0, new-style run-length: per channel, a run of 5 then a literal of 4.
    body += bytes([2, 2, 0, w])
    for c in range(4):
        body += bytes([128 + 5, row0[0][c], 4] + [row0[5][c]] * 4)
    # Scanline 1 flat (the older form, which the format still allows).
    for px in row1:
        body += bytes(px)
    path = tmp_path / "x.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y %d +X %d\n" % (h, w) + bytes(body))
    img = m.read_hdr(path)
    assert img.shape == (2, 9, 3)
    assert np.allclose(img[0, 0], [0.5, 0.25, 2.0], rtol=1e-2)
    assert np.allclose(img[0, 8], [1.0, 1.0, 1.0], rtol=1e-2)
    assert np.allclose(img[1, 0], 0.0) and np.allclose(img[1, 3], [0.5, 0, 0], rtol=1e-2)


def test_the_camera_keeps_a_flat_field_and_its_light():
    # A flat grey passes the blur, glare and motion blur unchanged (the kernel sums to 1) and
    # comes out at its sRGB value within the noise.
    p = m.draw(random.Random(1), 0, "ring", 448, 448, 0, False)
    p.update(shot=0.0, read=0.0, bloom_g=0.05, blur_len=4.0)
    out = m.camera(np.full((64, 80, 3), 0.2, dtype=np.float32), p)
    want = 1.055 * 0.2 ** (1 / 2.4) - 0.055
    assert out.shape == (64, 80, 3)
    assert np.abs(out.astype(float) / 255 - want).max() < 1.5 / 255
