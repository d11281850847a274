"""Fixtures for the client's tests: a real apbr-server started on port 0 over small datasets
made here, and sessions whose every message is checked against protocol/schema/.

Binaries come from the environment (the ctest entry sets them), else from the release build:
  APBR_SERVER      apbr-server  (default: build/release/server/apbr-server)
  APBR_TOOL_APBR   apbr         (default: build/release/tools/apbr/apbr)
A missing binary skips the tests that need it; with APBR_REQUIRE_ALL=1 (CI) it fails them.
APBR_TEST_OUTPUT names a folder for the server logs (default: pytest's temporary folder).
"""
from __future__ import annotations

import importlib.util
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

import numpy as np
import pytest

CLIENT_ROOT = Path(__file__).resolve().parent.parent
REPO_ROOT = CLIENT_ROOT.parent
sys.path.insert(0, str(CLIENT_ROOT / "src"))

from apbr_client import Session  # noqa: E402

START_SECONDS = 60  # the server prints its "listening on" line within this
STOP_SECONDS = 30   # SIGTERM, then SIGKILL
#: Small enough for llvmpipe on 2 cores: one 48 x 24 x 24 brick, 96 x 96 frames.
DIMS = (48, 24, 24)
VIEWPORT = (96, 96)
TOKEN = "0123456789abcdef-python-client-test"


def _binary(variable: str, default: Path) -> Path:
    path = Path(os.environ.get(variable) or default)
    if not (path.is_file() and os.access(path, os.X_OK)):
        message = f"{variable}: no executable at {path} (build it, or set {variable})"
        if os.environ.get("APBR_REQUIRE_ALL") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def server_binary() -> Path:
    return _binary("APBR_SERVER", REPO_ROOT / "build/release/server/apbr-server")


@pytest.fixture(scope="session")
def apbr_binary() -> Path:
    return _binary("APBR_TOOL_APBR", REPO_ROOT / "build/release/tools/apbr/apbr")


@pytest.fixture(scope="session")
def output_dir(tmp_path_factory) -> Path:
    root = os.environ.get("APBR_TEST_OUTPUT")
    path = Path(root) / "client-python" if root else tmp_path_factory.mktemp("output")
    path.mkdir(parents=True, exist_ok=True)
    return path


def blob_volume(step: int) -> np.ndarray:
    """Two smooth blobs, one moving along x with the step: a (z, y, x) uint8 volume."""
    z, y, x = np.mgrid[0:DIMS[2], 0:DIMS[1], 0:DIMS[0]].astype(np.float64)
    v = 200 * np.exp(-(((x - 16 - 8 * step) / 9) ** 2 + ((y - 12) / 6) ** 2 + ((z - 12) / 6) ** 2))
    v += 120 * np.exp(-(((x - 34) / 6) ** 2 + ((y - 10) / 5) ** 2 + ((z - 14) / 5) ** 2))
    return v.astype(np.uint8)


@pytest.fixture(scope="session")
def data_root(tmp_path_factory, apbr_binary) -> Path:
    """Two datasets: ``sample``, the blood-flow-like scene (two fields and a vessel-wall mesh),
    and ``blobs``, one field and no mesh: with the expected I-PBR estimator nothing in it is
    random, so its frames can be compared with an offline render exactly."""
    root = tmp_path_factory.mktemp("data")
    dims = ",".join(map(str, DIMS))
    subprocess.run([str(apbr_binary), "synth", "--out", str(root / "sample.zarr"), "--dims", dims,
                    "--steps", "2"], check=True, capture_output=True)
    raws = []
    for step in range(2):
        raw = root.parent / f"blob{step}.raw"
        blob_volume(step).tofile(raw)
        raws.append(str(raw))
    subprocess.run([str(apbr_binary), "convert", "--out", str(root / "blobs.zarr"), "--raw-dims", dims,
                    "--raw-type", "uint8", "--field", "density", *raws], check=True, capture_output=True)
    return root


class ServerProcess:
    """apbr-server as a child process: started on ``port`` (0: a free one), its URL read from
    its "listening on http://ADDR:PORT/" line, its log in ``log``."""

    def __init__(self, binary: Path, data_root: Path, log: Path, port: int = 0, token: Optional[str] = None,
                 options: Optional[Dict[str, str]] = None) -> None:
        env = dict(os.environ)
        env.pop("APBR_AUTH_TOKEN", None)
        if token is not None:
            env["APBR_AUTH_TOKEN"] = token
        self.log = log
        self._log_file = open(log, "ab")
        options = {"--port": str(port), "--data-root": str(data_root), "--log-level": "info",
                   "--session-budget-mb": "256", "--gpu-budget-mb": "1024", **(options or {})}
        self.process = subprocess.Popen(
            [str(binary), *[a for pair in options.items() for a in pair]],
            stdout=subprocess.PIPE, stderr=self._log_file, env=env)
        line = self._read_line(START_SECONDS)
        match = re.match(r"listening on http://([^/]+):(\d+)/", line)
        if not match:
            self.stop()
            raise RuntimeError(f"apbr-server did not start: {line!r} (log: {log})")
        self.port = int(match.group(2))
        self.url = f"ws://127.0.0.1:{self.port}/ws"

    def _read_line(self, seconds: float) -> str:
        import selectors
        assert self.process.stdout is not None
        selector = selectors.DefaultSelector()
        selector.register(self.process.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + seconds
        data = b""
        while b"\n" not in data and time.monotonic() < deadline:
            if selector.select(timeout=0.2):
                chunk = os.read(self.process.stdout.fileno(), 256)
                if not chunk:
                    break
                data += chunk
        selector.close()
        return data.decode(errors="replace").strip()

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(STOP_SECONDS)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        self._log_file.close()
        return self.process.returncode


@pytest.fixture(scope="session")
def start_server(server_binary, data_root, output_dir):
    """Starts a server (``start_server(port=0, token=None, options={"--flag": "value"})``); every
    one is stopped at the end."""
    started: List[ServerProcess] = []

    def start(port: int = 0, token: Optional[str] = None, options: Optional[Dict[str, str]] = None) -> ServerProcess:
        server = ServerProcess(server_binary, data_root, output_dir / f"server-{len(started)}.log", port, token, options)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


@pytest.fixture(scope="session")
def server(start_server) -> ServerProcess:
    """The server most tests share."""
    return start_server()


def _load_schema_module():
    spec = importlib.util.spec_from_file_location("apbr_protocol_validate", REPO_ROOT / "protocol/schema/validate.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


class SchemaCheck:
    """Checks messages against protocol/schema/protocol.schema.json, read as strictly as the
    server reads them (validate.py's loader); collects what fails."""

    def __init__(self) -> None:
        self.module = _load_schema_module()
        self.validators = self.module.validators()
        self.problems: List[str] = []
        self.sent: List[str] = []
        self.counts: Dict[str, int] = {}

    def check(self, entry: str, text: str) -> Optional[str]:
        try:
            message = self.module.load_message(text.encode("utf-8"))
        except ValueError as e:
            return f"{entry}: not protocol JSON: {e}: {text[:200]}"
        errors = list(self.validators[entry].iter_errors(message))
        if errors:
            best = self.module.explain(self.module.jsonschema.exceptions.best_match(errors))
            return f"{entry}: {best.message[:300]}: {text[:300]}"
        return None

    def on_send(self, text: str) -> None:
        self.sent.append(text)
        problem = self.check("client_message", text)
        if problem:
            self.problems.append(problem)
            raise AssertionError(f"the package sent a message the schema rejects: {problem}")

    def on_receive(self, kind: str, message: dict) -> None:
        import json
        self.counts[kind] = self.counts.get(kind, 0) + 1
        problem = self.check(kind, json.dumps(message, ensure_ascii=False))
        if problem:
            self.problems.append(problem)


@pytest.fixture(scope="session")
def schema() -> SchemaCheck:
    return SchemaCheck()


@pytest.fixture
def connect(server, schema) -> Callable[..., Session]:
    """``connect(url=None, check_sent=True, **options)``: a connected Session (96 x 96 by default)
    whose every message sent and received is checked against the schema (sent ones only with
    ``check_sent``: a test that sends a bad message on purpose); closed after the test."""
    sessions: List[Session] = []
    first_problem = len(schema.problems)

    def make(url: Optional[str] = None, check_sent: bool = True, **options) -> Session:
        options.setdefault("viewport", VIEWPORT)
        options.setdefault("timeout", 60.0)
        session = Session(url or server.url, on_send=schema.on_send if check_sent else schema.sent.append,
                          on_receive=schema.on_receive, **options)
        sessions.append(session)
        session.connect()
        return session

    yield make
    for session in sessions:
        session.close()
    assert schema.problems[first_problem:] == [], "messages the schema rejects"
