"""pytest fixtures: the REAL `adaspace serve` binary (for the tests that compare the
embedded session with the server's) and helpers. The binary is $ADASPACE_BIN, else
<repo>/target/release/adaspace (scripts/test-all builds it first)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import adaspace
from adaspace.server import LocalServer, ServerStartError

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


@pytest.fixture
def server(tmp_path):
    """A fresh server per test: the buffer's shard hint then starts where a fresh
    embedded session's does."""
    try:
        srv = LocalServer(binary=server_binary(), data_dir=tmp_path / "data").start()
    except ServerStartError as exc:
        pytest.fail(f"could not start the adaspace server: {exc}", pytrace=False)
    yield srv
    srv.stop(timeout=15)


@pytest.fixture
def client(server):
    with adaspace.Client(server.target, timeout=60) as c:
        c.wait_ready()
        yield c
