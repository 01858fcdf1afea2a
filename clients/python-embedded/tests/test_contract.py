"""The embedded `Session` and the gRPC `adaspace.Session` against their one contract,
`adaspace.types.SessionProtocol`: every member of the contract exists on both with the
contract's signature (parameter names, kinds, defaults and resolved annotations), an
embedded session is an instance of it, and the embedded package imports no private
name of the client."""

from __future__ import annotations

import ast
import inspect
import pathlib
import typing
from typing import Any, Dict, Tuple

import adaspace
import adaspace_embedded
from adaspace.types import SessionProtocol

# What `__enter__` returns names each class itself.
_OWN_RETURN = {"__enter__"}


def contract_members() -> Dict[str, str]:
    """Every member of the contract: name -> "method", "property" or "attribute"."""
    members = {name: "attribute" for name in typing.get_type_hints(SessionProtocol)}
    for name, value in vars(SessionProtocol).items():
        if name.startswith("_") and name not in ("__enter__", "__exit__"):
            continue
        if isinstance(value, property):
            members[name] = "property"
        elif inspect.isfunction(value):
            members[name] = "method"
    return members


def signature_of(cls: type, name: str) -> Tuple[Any, ...]:
    """`cls.name`'s signature with its annotations resolved, as a comparable tuple."""
    member = inspect.getattr_static(cls, name)
    func = member.fget if isinstance(member, property) else member
    sig = inspect.signature(func, eval_str=True)
    params = tuple((p.name, p.kind, p.default, p.annotation) for p in sig.parameters.values())
    returns = None if name in _OWN_RETURN else sig.return_annotation
    return (isinstance(member, property), params, returns)


def test_both_sessions_have_every_member_of_the_contract_with_its_signature():
    members = contract_members()
    assert {"id", "info", "dims", "nearest", "adapt", "update_policy", "delete", "__exit__"} <= set(members)
    for name, kind in members.items():
        if kind == "attribute":
            continue  # set by the constructors: checked on an instance below
        want = signature_of(SessionProtocol, name)
        for cls in (adaspace.Session, adaspace_embedded.Session):
            assert signature_of(cls, name) == want, f"{cls.__module__}.{cls.__name__}.{name}"


def test_the_comparison_sees_a_changed_default():
    class Other:
        def nearest(self, proto_actions: Any, k: int = 2, record: bool = True) -> None:
            raise NotImplementedError

    assert signature_of(Other, "nearest") != signature_of(SessionProtocol, "nearest")


def test_an_embedded_session_satisfies_the_contract():
    with adaspace_embedded.Session([0.0], [1.0], 15, adaptation="manual") as session:
        assert isinstance(session, SessionProtocol)
        assert isinstance(session.id, str) and session.info.id == session.id


def test_the_embedded_package_imports_no_private_name_of_the_client():
    package = pathlib.Path(adaspace_embedded.__file__).parent
    for path in package.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from {node.module}"
