"""Watching a job live (``rebar-cell run --serve``): rerun's gRPC server inside the job's process, and
rerun's web viewer beside it, so the operator opens one address on a laptop or a tablet.

The gRPC server buffers the recording, so a viewer that connects late sees the job from its start, and
one that drops costs the job nothing: the server only stops serving it. Both listen on the loopback
interface unless the operator names an address. The web viewer is rerun's own command (``rerun
--serve-web``) run as a child process, because the SDK's in-process web viewer listens on every
interface; if it fails to start, the job goes on and the native viewer can still connect.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

DEFAULT_PORT = 9090
"""The web viewer's port (rerun's own default); the gRPC server takes the next one."""
LOOPBACK = "127.0.0.1"
SERVER_MEMORY_LIMIT = "512MiB"
"""What the gRPC server keeps for late viewers: a few hundred stations at about 1 MB each."""


class LiveViewError(ValueError):
    """The ``--serve`` address can't be used."""


@dataclass(frozen=True)
class ServeAddress:
    """Where to listen: ``host`` (an interface address; loopback by default) and the web viewer's
    ``port``; the gRPC server listens on ``port + 1``."""

    host: str = LOOPBACK
    port: int = DEFAULT_PORT

    @property
    def grpc_port(self) -> int:
        return self.port + 1


def parse_serve(text: str | None) -> ServeAddress:
    """``PORT``, ``HOST:PORT``, ``HOST`` or nothing (``--serve`` alone). Raises LiveViewError."""
    if not text:
        return ServeAddress()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = ("", text) if text.isdigit() else (text, str(DEFAULT_PORT))
    host = host.strip("[]") or LOOPBACK
    try:
        port = int(port_text)
    except ValueError:
        raise LiveViewError(f"--serve {text!r}: the port must be a number") from None
    if not 1 <= port <= 65534:
        raise LiveViewError(f"--serve {text!r}: the port must be in 1..65534 (the gRPC server takes port + 1)")
    return ServeAddress(host, port)


class LiveView:
    """The job's live view; ``sink`` goes to the recording stream's sinks, ``url`` to the operator."""

    def __init__(self, address: ServeAddress) -> None:
        self.address = address
        shown = _reachable_name(address.host)
        self.grpc_url = f"rerun+http://{_url_host(shown)}:{address.grpc_port}/proxy"
        self.url = f"http://{_url_host(shown)}:{address.port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"
        self.sink = rr.GrpcServerSink(bind_ip=address.host, port=address.grpc_port,
                                      server_memory_limit=SERVER_MEMORY_LIMIT,
                                      cors_allow_origin=[f"http://{_url_host(shown)}:{address.port}"])
        self._viewer: subprocess.Popen[bytes] | None = None
        self.viewer_error: str | None = None

    def start_web_viewer(self) -> None:
        """Start rerun's web viewer; on failure say why in ``viewer_error`` (the job goes on)."""
        command = [*_rerun_executable(), "--serve-web", "--bind", self.address.host,
                   "--web-viewer-port", str(self.address.port), self.grpc_url]
        try:
            # A session of its own, so that closing ends the whole group (the wrapper and the binary).
            self._viewer = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            self.viewer_error = f"the web viewer did not start ({exc}); connect a viewer to {self.grpc_url}"
            return
        time.sleep(0.2)
        if self._viewer.poll() is not None:
            self.viewer_error = (f"the web viewer exited at once (port {self.address.port} in use?); connect a "
                                 f"viewer to {self.grpc_url}")
            self._viewer = None

    def close(self) -> None:
        viewer, self._viewer = self._viewer, None
        if viewer is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, signal.SIGTERM)
        try:
            viewer.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(viewer.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                viewer.wait(timeout=5)


def _rerun_executable() -> list[str]:
    """rerun's own binary, shipped inside the rerun-sdk wheel (its Python wrapper only re-launches it)."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    return [str(binary)] if binary.is_file() else [sys.executable, "-m", "rerun_cli"]


def _reachable_name(host: str) -> str:
    """The name a laptop uses to reach an address given as "every interface"."""
    return socket.gethostname() if host in ("0.0.0.0", "::") else host


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host
