"""Shared helpers for the tests that drive the service (`ptzloc run --config FILE`) from outside:
free ports, the TOML config, starting the service and stopping it with SIGTERM.

Run: PTZLOC_BIN=target/debug/ptzloc python -m pytest -s tests/python
"""

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

BIN = os.environ.get("PTZLOC_BIN", "target/debug/ptzloc")

# The site of these tests: the camera base's x axis (pan 0) points 30° east of north, and the base
# stands 1 m north, 2 m east and 1.5 m up from the local origin.
HEADING_DEG = 30.0
CAMERA_NED_M = [1.0, 2.0, -1.5]

# sysexits' EX_CONFIG: what the service exits with on a config it rejects.
EXIT_CONFIG = 78


def free_tcp_port():
    """A TCP port on 127.0.0.1 that was free a moment ago (for a port the service binds)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def udp_listener(timeout=0.2):
    """A UDP socket bound to a free port on 127.0.0.1, kept open by the test, so no other process can
    take the port between choosing it and the service sending to it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout)
    return s


def base_config(tmp_path):
    """The sections every service test has: the real-time simulator, its virtual PTZ head, the site."""
    return {
        "source": {"kind": "sim", "scenario": "s-path", "fps": 12.5},
        "camera": {"url": "sim"},
        "site": {
            "heading_deg": HEADING_DEG,
            "camera_ned_m": list(CAMERA_NED_M),
            "frame": "local_ned",
        },
    }


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string for the characters used here
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def toml_text(cfg):
    """cfg: {"section" or "dotted.section": {key: value}} → TOML text, sections in insertion order."""
    out = []
    for section, table in cfg.items():
        out.append(f"[{section}]")
        out.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
        out.append("")
    return "\n".join(out)


def write_config(tmp_path, cfg):
    path = Path(tmp_path) / "ptzloc.toml"
    path.write_text(toml_text(cfg))
    return path


class Service:
    """One `ptzloc run --config FILE` process; stderr (its human log) goes to a file, so a chatty
    service can never block on a full pipe."""

    def __init__(self, tmp_path, cfg):
        self.config_path = write_config(tmp_path, cfg)
        self.config_text = self.config_path.read_text()
        self.stderr_path = Path(tmp_path) / "ptzloc.stderr"
        self.stdout_path = Path(tmp_path) / "ptzloc.stdout"
        if not os.path.exists(BIN):
            pytest.fail(f"no ptzloc binary at {BIN} (build it, or set PTZLOC_BIN)")
        self._err = open(self.stderr_path, "wb")
        self._out = open(self.stdout_path, "wb")
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [BIN, "run", "--config", str(self.config_path)],
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=self._err,
        )
        self.returncode = None
        self.stop_s = None

    def log_text(self, tail=4000):
        if not self._err.closed:
            self._err.flush()
        text = self.stderr_path.read_text(errors="replace")
        return text[-tail:]

    def describe(self):
        rc = self.proc.poll()
        why = ""
        if rc == EXIT_CONFIG:
            why = " (78: the config was rejected)"
        return (
            f"ptzloc run: exit status {rc}{why}\n--- config ---\n{self.config_text}"
            f"--- stderr (tail) ---\n{self.log_text()}"
        )

    def assert_running(self):
        if self.proc.poll() is not None:
            raise AssertionError("the service exited early\n" + self.describe())

    def stop(self, timeout=5.0):
        """SIGTERM, then wait; returns (exit status, seconds it took). Kills it past `timeout`."""
        if self.returncode is not None:
            return self.returncode, self.stop_s
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.returncode = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            self.returncode = "killed"
        self.stop_s = time.monotonic() - t0
        self._err.close()
        self._out.close()
        return self.returncode, self.stop_s

    def stop_cleanly(self, timeout=5.0):
        """stop(), and assert the contract: exit 0 on SIGTERM, within about a second."""
        running = self.proc.poll() is None
        rc, took = self.stop(timeout)
        assert running, "the service had exited before SIGTERM\n" + self.describe()
        assert rc == 0, f"SIGTERM: exit {rc} after {took:.2f} s\n" + self.describe()
        assert took < 3.0, f"SIGTERM: took {took:.2f} s to exit (contract: about 1 s)"
        return took


@pytest.fixture
def start_service(tmp_path):
    """start_service(cfg) → a running Service; whatever is still running at teardown is stopped."""
    services = []

    def start(cfg):
        svc = Service(tmp_path, cfg)
        services.append(svc)
        return svc

    yield start
    for svc in services:
        svc.stop()


def read_jsonl(path):
    lines = Path(path).read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]
