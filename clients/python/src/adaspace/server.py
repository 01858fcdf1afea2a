"""Start and stop a local `adaspace serve` process from Python (tests, benchmarks,
examples, notebooks).

By default the server listens on a Unix-domain socket in a fresh temporary directory
(`transport="tcp"` asks for `127.0.0.1:0` instead, `listen=` for anything else, several
at once included). It prints `adaspace listening on ADDR` once per listener as its first
stdout lines; `LocalServer` reads the addresses from there, keeps draining the server's
output (so a full pipe never blocks it) and stops it with SIGTERM, which lets the server
persist its sessions (and remove its socket file) before exiting.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import shutil
import signal
import subprocess
import sysconfig
import tempfile
import threading
from pathlib import Path
from typing import Deque, List, Optional, Sequence, Union

__all__ = ["LocalServer", "find_binary", "ServerStartError"]

_BANNER = "adaspace listening on "


class ServerStartError(RuntimeError):
    """`adaspace serve` exited, or printed something unexpected, before listening."""


def _candidate_roots() -> List[Path]:
    roots = []
    for start in (Path.cwd(), Path(__file__).resolve().parent):
        for p in (start, *start.parents):
            if (p / "Cargo.toml").is_file() and p not in roots:
                roots.append(p)
    return roots


def _target_dirs(root: Path) -> List[Path]:
    """Where cargo puts the workspace's output: $CARGO_TARGET_DIR, else what
    `cargo metadata` says (it knows config files too), else `root/target`."""
    dirs: List[Path] = []
    env = os.environ.get("CARGO_TARGET_DIR")
    if env:
        dirs.append(Path(env) if Path(env).is_absolute() else root / env)
    cargo = shutil.which("cargo")
    if cargo:
        try:
            out = subprocess.run(
                [cargo, "metadata", "--format-version", "1", "--no-deps", "--offline"],
                cwd=root, capture_output=True, text=True, timeout=30, check=True,
            ).stdout
            dirs.append(Path(json.loads(out)["target_directory"]))
        except (OSError, subprocess.SubprocessError, ValueError, KeyError):
            pass
    dirs.append(root / "target")
    return dirs


def _installed_binary() -> Optional[str]:
    """`adaspace` in this Python environment's scripts directory, where the
    `adaspace-server` wheel puts it: found there even when the environment is not
    activated (its `bin` not on PATH), as with `venv/bin/python script.py`."""
    scripts = sysconfig.get_path("scripts")
    if scripts:
        exe = Path(scripts) / "adaspace"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    return None


#: What to do when no binary is found; every command works from a checkout.
INSTALL_HINT = (
    "set ADASPACE_BIN, or install the server: pip install ./clients/python-server "
    "(the wheel puts `adaspace` on this environment's PATH), cargo install --locked --path . "
    "(from the repository root), or cargo build --release (LocalServer finds target/release/adaspace)"
)


def find_binary() -> Optional[str]:
    """The `adaspace` binary: $ADASPACE_BIN, else `release/adaspace` or `debug/adaspace`
    in the enclosing Cargo workspace's target directory (`CARGO_TARGET_DIR` and cargo's
    config honoured), else the one the `adaspace-server` wheel installed in this Python
    environment, else `adaspace` on PATH (`cargo install` puts it in ~/.cargo/bin)."""
    env = os.environ.get("ADASPACE_BIN")
    if env:
        return env
    for root in _candidate_roots():
        for target in _target_dirs(root):
            for profile in ("release", "debug"):
                exe = target / profile / "adaspace"
                if exe.is_file() and os.access(exe, os.X_OK):
                    return str(exe)
    return _installed_binary() or shutil.which("adaspace")


class LocalServer:
    """A child `adaspace serve --listen LISTEN --data-dir DIR` process.

    `transport`: "unix" (default: a socket `adaspace.sock` in a fresh temp dir, the
    fastest way to a server on this host) or "tcp" (`127.0.0.1:0`). `listen`: one
    `--listen` value or a list of them, overriding `transport`; `target` is the first
    one's address as bound, `targets` all of them. `data_dir=None` uses a fresh temp dir
    (removed on `cleanup()`); pass the same dir to a
    second `LocalServer` to restart on the same data. `metrics_listen` defaults to "off"
    because the server's default metrics port is fixed, so two local servers would
    collide on it; None leaves the flag out. Use as a context manager, or call
    `start()` and `stop()`.
    """

    def __init__(
        self,
        binary: Optional[str] = None,
        data_dir: Union[str, os.PathLike, None] = None,
        listen: Union[str, Sequence[str], None] = None,
        metrics_listen: Optional[str] = "off",
        args: Sequence[str] = (),
        env: Optional[dict] = None,
        startup_timeout: float = 60.0,
        transport: str = "unix",
    ):
        found = binary or find_binary()
        if not found:
            raise ServerStartError(f"no adaspace binary: {INSTALL_HINT}")
        self.binary: str = found
        self._own_dir: Optional[tempfile.TemporaryDirectory] = None
        if data_dir is None:
            self._own_dir = tempfile.TemporaryDirectory(prefix="adaspace-data-")
            data_dir = self._own_dir.name
        self.data_dir = str(data_dir)
        self._sock_dir: Optional[tempfile.TemporaryDirectory] = None
        if listen is None:
            if transport == "unix":
                # Its own short directory: a socket path has at most 107 bytes.
                self._sock_dir = tempfile.TemporaryDirectory(prefix="adaspace-sock-")
                listen = "unix:" + os.path.join(self._sock_dir.name, "adaspace.sock")
            elif transport == "tcp":
                listen = "127.0.0.1:0"
            else:
                raise ValueError(f"transport must be 'unix' or 'tcp', got {transport!r}")
        self.listen: List[str] = [listen] if isinstance(listen, str) else list(listen)
        if not self.listen:
            raise ValueError("listen: at least one address")
        self.metrics_listen = metrics_listen
        self.args = list(args)
        self.env = env
        self.startup_timeout = startup_timeout
        self.address: Optional[str] = None
        self.addresses: List[str] = []
        self.proc: Optional[subprocess.Popen] = None
        # The tail of stdout+stderr, for failure messages.
        self._log: Deque[str] = collections.deque(maxlen=200)
        self._threads: List[threading.Thread] = []

    @property
    def target(self) -> str:
        """The first listener's address: `host:port`, or `unix:PATH` (both `Client` targets)."""
        if self.address is None:
            raise RuntimeError("server not started")
        return self.address

    @property
    def targets(self) -> List[str]:
        """Every listener's address, in `listen` order."""
        if self.address is None:
            raise RuntimeError("server not started")
        return list(self.addresses)

    def log_tail(self, lines: int = 40) -> str:
        return "\n".join(list(self._log)[-lines:])

    def _drain(self, stream, first_lines: "Optional[queue.Queue[Optional[str]]]", wanted: int = 0) -> None:
        for line in stream:
            line = line.rstrip("\n")
            if first_lines is not None and wanted > 0:
                first_lines.put(line)
                wanted -= 1
            self._log.append(line)
        if first_lines is not None and wanted > 0:
            first_lines.put(None)

    def start(self) -> "LocalServer":
        cmd = [self.binary, "serve"]
        for listen in self.listen:
            cmd += ["--listen", listen]
        cmd += ["--data-dir", self.data_dir]
        if self.metrics_listen is not None:
            cmd += ["--metrics-listen", self.metrics_listen]
        cmd += self.args
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
            env=self.env,
        )
        first: "queue.Queue[Optional[str]]" = queue.Queue()
        banners = len(self.listen)
        for stream, q, n in ((self.proc.stdout, first, banners), (self.proc.stderr, None, 0)):
            t = threading.Thread(target=self._drain, args=(stream, q, n), daemon=True, name="adaspace-serve-log")
            t.start()
            self._threads.append(t)
        addresses = []
        for _ in range(banners):
            try:
                line = first.get(timeout=self.startup_timeout)
            except queue.Empty:
                self.kill()
                raise ServerStartError(
                    f"{' '.join(cmd)}: no banner within {self.startup_timeout} s\n{self.log_tail()}"
                ) from None
            if line is None or not line.startswith(_BANNER):
                code = self.proc.poll()
                self.kill()
                raise ServerStartError(
                    f"{' '.join(cmd)}: expected '{_BANNER}ADDR' for each --listen, got {line!r} "
                    f"(exit code {code})\n{self.log_tail()}"
                )
            addr = line[len(_BANNER) :].strip()
            for scheme in ("http://", "https://"):
                if addr.startswith(scheme):
                    addr = addr[len(scheme) :]
            addresses.append(addr.rstrip("/"))
        self.addresses = addresses
        self.address = addresses[0]
        return self

    def stop(self, timeout: float = 30.0) -> Optional[int]:
        """SIGTERM (graceful: the server persists and exits), SIGKILL after `timeout` s.
        Returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._join()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: no chance to persist (for crash tests)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._join()

    def _join(self) -> None:
        for t in self._threads:
            t.join(timeout=5)
        self._threads = []
        # The readers are done with the pipes (the process has exited): close them here,
        # or the garbage collector does, with a ResourceWarning for each.
        if self.proc is not None:
            for stream in (self.proc.stdout, self.proc.stderr):
                if stream is not None:
                    stream.close()

    def cleanup(self) -> None:
        """Stop the server and remove its temp data dir (if this object made it)."""
        self.stop()
        if self._own_dir is not None:
            self._own_dir.cleanup()
            self._own_dir = None
        if self._sock_dir is not None:
            self._sock_dir.cleanup()
            self._sock_dir = None

    def __enter__(self) -> "LocalServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.cleanup()
