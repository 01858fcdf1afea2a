"""`adaspace.embedded`: the embedded (in-process) mode, from the separate
`adaspace-embedded` package (a Rust extension; `pip install clients/python-embedded`).

    from adaspace.embedded import Session
    session = Session(low=[-2.0], high=[2.0], size=255)   # no server
    result = session.nearest([0.3], k=25)                  # the same NearestResult

The gRPC `Session` and this one have the same methods, result types and exceptions.
This module only re-exports, so `import adaspace` never needs Rust.
"""

try:
    from adaspace_embedded import Session
except ImportError as exc:  # pragma: no cover - depends on what is installed
    raise ImportError(
        "adaspace.embedded needs the adaspace-embedded package, built from source with the "
        "Rust toolchain: pip install ./clients/python-embedded"
    ) from exc

__all__ = ["Session"]
