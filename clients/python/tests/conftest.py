"""pytest fixtures: the REAL `adaspace serve` binary on port 0 with a temp data dir.

The binary is $ADASPACE_BIN, else <repo>/target/release/adaspace, else target/debug.
Without one the server tests fail (CI must build it first); set
ADASPACE_SKIP_WITHOUT_SERVER=1 to skip them instead while the server is unavailable.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # fake_server.py

import adaspace  # noqa: E402
from adaspace.server import LocalServer, ServerStartError  # noqa: E402

REPO = Path(__file__).resolve().parents[3]


def server_binary() -> str:
    env = os.environ.get("ADASPACE_BIN")
    if env:
        return env
    for profile in ("release", "debug"):
        exe = REPO / "target" / profile / "adaspace"
        if exe.is_file():
            return str(exe)
    return str(REPO / "target" / "release" / "adaspace")


def _start(data_dir, args=(), listen="127.0.0.1:0") -> LocalServer:
    binary = server_binary()
    try:
        if not os.access(binary, os.X_OK):
            raise ServerStartError(f"{binary} does not exist or is not executable (cargo build --release)")
        return LocalServer(binary=binary, data_dir=data_dir, args=args, listen=listen).start()
    except ServerStartError as exc:
        if os.environ.get("ADASPACE_SKIP_WITHOUT_SERVER") == "1":
            pytest.skip(f"adaspace server unavailable: {exc}")
        pytest.fail(f"could not start the adaspace server: {exc}", pytrace=False)


@pytest.fixture
def start_server(tmp_path):
    """A factory: start_server(data_dir=None, args=(), listen=...) -> a running
    LocalServer (extra `serve` flags in args); all are stopped (SIGTERM, then SIGKILL) at the end of the test."""
    started = []

    def factory(data_dir=None, args=(), listen="127.0.0.1:0"):
        server = _start(data_dir or (tmp_path / "data"), args, listen)
        started.append(server)
        return server

    yield factory
    for server in started:
        server.stop(timeout=15)


@pytest.fixture(scope="module")
def real_server(tmp_path_factory):
    server = _start(tmp_path_factory.mktemp("adaspace-data"))
    yield server
    server.stop(timeout=15)


@pytest.fixture
def real_client(real_server):
    with adaspace.Client(real_server.target, timeout=60) as client:
        yield client
