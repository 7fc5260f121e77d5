"""The service's MAVLink output read by a third-party decoder (PyPI `pymavlink`, common dialect,
MAVLink 2): HEARTBEAT at 1 Hz and one ODOMETRY (#331) per estimate, each matching the trajectory log
line with the same time_usec, and the log's local frame checked against the site conversion
computed here independently.

Run: PTZLOC_BIN=target/debug/ptzloc python -m pytest -s tests/python/test_mavlink_odometry.py
"""

import math
import re
import time
from datetime import datetime, timezone

import pytest

pytest.importorskip("pymavlink")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from conftest import CAMERA_NED_M, HEADING_DEG, base_config, read_jsonl, udp_listener  # noqa: E402

SYSTEM_ID = 42  # not the default 1, so the test sees the configured value
COMPONENT_ID = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

# Upper-right triangle of the 6×6 pose covariance (x y z roll pitch yaw), row-major: the index of
# (row, col) for the position block; every other entry involves orientation and is NaN.
POSE_COV_INDEX = {(0, 0): 0, (0, 1): 1, (0, 2): 2, (1, 1): 6, (1, 2): 7, (2, 2): 11}

LOG_KEYS = [
    "t_mono_s", "t_utc", "time_usec", "frame_index", "lock", "x_m", "y_m", "z_m", "covariance_m2",
    "local", "rho_m", "rho_var_m2", "azimuth_rad", "elevation_rad", "pan_rad", "tilt_rad",
    "zoom_state", "hfov_rad", "score", "reset_counter", "quality",
]


def mavlink_config(tmp_path, port, frame="local_ned"):
    cfg = base_config(tmp_path)
    cfg["site"]["frame"] = frame
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    cfg["output.log"] = {"dir": str(log_dir)}
    cfg["output.mavlink"] = {
        "url": f"udp:127.0.0.1:{port}",
        "system_id": SYSTEM_ID,
        "component_id": COMPONENT_ID,
    }
    return cfg, log_dir / "trajectory.jsonl"


def collect(svc, sock, want_odometry, max_s):
    """Reads datagrams until `want_odometry` ODOMETRY and a HEARTBEAT have come, or `max_s` passed.
    Returns (heartbeats, odometry, other message types seen, bad frames, seconds)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True  # bad bytes come back as MAVLink_bad_data instead of raising
    heartbeats, odometry, others, bad = [], [], {}, []
    t0 = time.monotonic()
    while time.monotonic() - t0 < max_s:
        if len(odometry) >= want_odometry and heartbeats:
            break
        try:
            data = sock.recv(65536)
        except TimeoutError:
            data = None
        if data is None:
            svc.assert_running()
            continue
        for m in parser.parse_buffer(data) or []:
            kind = m.get_type()
            if kind == "HEARTBEAT":
                heartbeats.append(m)
            elif kind == "ODOMETRY":
                odometry.append(m)
            elif kind == "BAD_DATA":
                bad.append(m)
            else:
                others[kind] = others.get(kind, 0) + 1
    return heartbeats, odometry, others, bad, time.monotonic() - t0


def close(a, b, rel, abs_=0.0):
    return math.isclose(a, b, rel_tol=rel, abs_tol=abs_)


def parse_rfc3339(s):
    # Python 3.11's fromisoformat wants at most 6 fractional digits; RFC 3339 allows any number.
    m = re.fullmatch(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d)(\.\d+)?(Z|[+-]\d\d:\d\d)", s)
    assert m, f"t_utc is not RFC 3339: {s!r}"
    frac = (m.group(2) or ".0")[:7]
    tz = "+00:00" if m.group(3) == "Z" else m.group(3)
    return datetime.fromisoformat(m.group(1) + frac + tz)


def site_to_local_ned(x, y, z):
    """The camera base frame (x forward at pan 0, y left, z up) → local NED, from the site config."""
    h = math.radians(HEADING_DEG)
    n0, e0, d0 = CAMERA_NED_M
    return (
        n0 + x * math.cos(h) + y * math.sin(h),
        e0 + x * math.sin(h) - y * math.cos(h),
        d0 - z,
    )


def rotate_covariance(c):
    """R C Rᵀ with R the rotation part of site_to_local_ned."""
    h = math.radians(HEADING_DEG)
    r = [[math.cos(h), math.sin(h), 0.0], [math.sin(h), -math.cos(h), 0.0], [0.0, 0.0, -1.0]]
    rc = [[sum(r[i][k] * c[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return [[sum(rc[i][k] * r[j][k] for k in range(3)) for j in range(3)] for i in range(3)]


def check_heartbeats(heartbeats):
    assert heartbeats, "no HEARTBEAT"
    for hb in heartbeats:
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, hb
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID, hb
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSTEM_ID, COMPONENT_ID), hb


def check_odometry_fields(od, frame_id):
    where = f"ODOMETRY time_usec={od.time_usec}"
    assert (od.get_srcSystem(), od.get_srcComponent()) == (SYSTEM_ID, COMPONENT_ID), where
    assert od.frame_id == frame_id, (where, od.frame_id)
    assert od.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD, (where, od.child_frame_id)
    assert od.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION, (where, od.estimator_type)
    assert math.isnan(od.q[0]), (where, "orientation is unknown: q[0] must be NaN", od.q)
    assert all(math.isnan(v) for v in (od.vx, od.vy, od.vz)), (where, od.vx, od.vy, od.vz)
    assert math.isnan(od.velocity_covariance[0]), (where, od.velocity_covariance)
    assert 0 <= od.quality <= 100, (where, od.quality)
    assert od.pose_covariance[0] > 0, (where, od.pose_covariance)
    position = set(POSE_COV_INDEX.values())
    for i, v in enumerate(od.pose_covariance):
        if i in position:
            assert math.isfinite(v), (where, i, od.pose_covariance)
        else:
            assert math.isnan(v), (where, f"pose_covariance[{i}] involves orientation: NaN", v)


def check_against_log(od, line):
    where = f"ODOMETRY time_usec={od.time_usec} vs log frame {line.get('frame_index')}"
    local = line["local"]
    for got, key in ((od.x, "n_m"), (od.y, "e_m"), (od.z, "d_m")):
        assert close(got, local[key], 1e-3, 1e-3), (where, key, got, local[key])
    cov = local["covariance_m2"]
    for (r, c), i in POSE_COV_INDEX.items():
        assert close(od.pose_covariance[i], cov[r][c], 1e-4, 1e-12), (where, i, od.pose_covariance[i], cov[r][c])
    assert od.reset_counter == line["reset_counter"], (where, od.reset_counter, line["reset_counter"])
    assert od.quality == line["quality"], (where, od.quality, line["quality"])


def check_log_line(line, frame):
    missing = [k for k in LOG_KEYS if k not in line]
    assert not missing, (f"log line lacks {missing}", line)
    assert line["lock"] in ("locked", "searching"), line["lock"]
    assert isinstance(line["time_usec"], int) and isinstance(line["frame_index"], int), line
    assert isinstance(line["quality"], int) and 0 <= line["quality"] <= 100, line["quality"]
    local = line["local"]
    assert local["frame"] == frame, local
    t = parse_rfc3339(line["t_utc"])
    exposure = datetime.fromtimestamp(line["time_usec"] / 1e6, tz=timezone.utc)
    assert abs((t - exposure).total_seconds()) < 5.0, (line["t_utc"], line["time_usec"])
    # UNIX epoch microseconds of an exposure that happened during this test.
    assert abs(line["time_usec"] / 1e6 - time.time()) < 600, line["time_usec"]
    c = line["covariance_m2"]
    assert len(c) == 3 and all(len(row) == 3 for row in c), c
    for i in range(3):
        assert c[i][i] > 0, c
        for j in range(3):
            assert close(c[i][j], c[j][i], 1e-9, 1e-15), ("covariance not symmetric", c)


def check_site_conversion(line):
    """The log's local NED position and covariance, computed here from its camera base frame ones."""
    local = line["local"]
    n, e, d = site_to_local_ned(line["x_m"], line["y_m"], line["z_m"])
    for want, key in ((n, "n_m"), (e, "e_m"), (d, "d_m")):
        assert close(local[key], want, 1e-6, 1e-6), (line["frame_index"], key, local[key], want)
    want_cov = rotate_covariance(line["covariance_m2"])
    scale = max(abs(v) for row in want_cov for v in row)
    for i in range(3):
        for j in range(3):
            assert close(local["covariance_m2"][i][j], want_cov[i][j], 1e-6, 1e-9 * scale), (
                line["frame_index"], i, j, local["covariance_m2"], want_cov)


def run_and_collect(tmp_path, start_service, frame, want_odometry, max_s):
    sock = udp_listener()
    try:
        cfg, log_path = mavlink_config(tmp_path, sock.getsockname()[1], frame)
        svc = start_service(cfg)
        heartbeats, odometry, others, bad, took = collect(svc, sock, want_odometry, max_s)
        stop_s = svc.stop_cleanly()
    finally:
        sock.close()
    print(
        f"\n[{frame}] {took:.1f} s listening: {len(heartbeats)} HEARTBEAT, {len(odometry)} ODOMETRY,"
        f" other {others or '-'}, {len(bad)} bad frames; SIGTERM → exit in {stop_s:.2f} s"
    )
    assert not bad, [str(b) for b in bad[:3]]
    assert log_path.exists(), "no trajectory log\n" + svc.describe()
    lines = read_jsonl(log_path)
    return svc, heartbeats, odometry, lines


def test_odometry_matches_trajectory_log(tmp_path, start_service):
    svc, heartbeats, odometry, lines = run_and_collect(
        tmp_path, start_service, "local_ned", want_odometry=10, max_s=12.0)
    check_heartbeats(heartbeats)
    assert len(odometry) >= 5, f"{len(odometry)} ODOMETRY\n" + svc.describe()
    for od in odometry:
        check_odometry_fields(od, mavlink2.MAV_FRAME_LOCAL_NED)

    assert lines, "empty trajectory log"
    by_time = {}
    for line in lines:
        check_log_line(line, "local_ned")
        check_site_conversion(line)
        assert line["time_usec"] not in by_time, ("two log lines with one time_usec", line["time_usec"])
        by_time[line["time_usec"]] = line
    frames = [line["frame_index"] for line in lines]
    assert frames == sorted(frames), "log lines out of frame order"
    stamps = [line["time_usec"] for line in lines]
    assert stamps == sorted(stamps), "log time_usec going backwards"

    for od in odometry:
        line = by_time.get(od.time_usec)
        assert line is not None, f"ODOMETRY time_usec={od.time_usec} has no log line"
        check_against_log(od, line)
    locked = sum(line["lock"] == "locked" for line in lines)
    print(f"log: {len(lines)} lines ({locked} locked), frames {frames[0]}..{frames[-1]},"
          f" quality {sorted({line['quality'] for line in lines})}")


def test_local_frd_frame_id(tmp_path, start_service):
    svc, heartbeats, odometry, lines = run_and_collect(
        tmp_path, start_service, "local_frd", want_odometry=2, max_s=12.0)
    check_heartbeats(heartbeats)
    assert odometry, "no ODOMETRY\n" + svc.describe()
    by_time = {line["time_usec"]: line for line in lines}
    for od in odometry:
        check_odometry_fields(od, mavlink2.MAV_FRAME_LOCAL_FRD)
        line = by_time.get(od.time_usec)
        assert line is not None, f"ODOMETRY time_usec={od.time_usec} has no log line"
        assert line["local"]["frame"] == "local_frd", line["local"]
        check_against_log(od, line)
