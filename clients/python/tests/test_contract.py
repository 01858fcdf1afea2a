"""The client's side of the session contract: a real gRPC `Session` is an
`adaspace.types.SessionProtocol`, and no module of the client imports a private name
of another package. The embedded package's tests compare the two sessions' signatures
member by member."""

from __future__ import annotations

import ast
import pathlib

import adaspace
from adaspace.types import SessionProtocol


def test_a_grpc_session_satisfies_the_contract(real_client):
    session = real_client.create_session([0.0], [1.0], 15, adaptation="manual")
    try:
        assert isinstance(session, SessionProtocol)
    finally:
        session.delete()


def test_no_module_of_the_client_imports_a_private_name_of_another_package():
    package = pathlib.Path(adaspace.__file__).parent
    for path in package.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from {node.module}"
