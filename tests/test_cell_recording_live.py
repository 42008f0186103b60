"""``--serve``: the recording streamed live on loopback, and a viewer that drops costs the job nothing."""

from __future__ import annotations

import socket
import urllib.request
from pathlib import Path

import pytest

from cell.devices import JobClock
from cell.live_view import LOOPBACK, LiveView, LiveViewError, ServeAddress, parse_serve
from cell.recording import RunRecorder, timeline_for
from tests.rrd_reading import rows


def _free_port_pair() -> int:
    """A port p with p and p + 1 both free just now."""
    for _ in range(50):
        with socket.socket() as a:
            a.bind((LOOPBACK, 0))
            port = a.getsockname()[1]
            with socket.socket() as b:
                try:
                    b.bind((LOOPBACK, port + 1))
                except OSError:
                    continue
        return int(port)
    raise AssertionError("no two adjacent free ports")


def _listening(port: int) -> set[str]:
    """The local addresses (hex, as /proc/net/tcp writes them) listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


@pytest.mark.parametrize(("text", "expected"), [
    (None, ServeAddress()), ("", ServeAddress()), ("8123", ServeAddress(LOOPBACK, 8123)),
    ("0.0.0.0:8123", ServeAddress("0.0.0.0", 8123)), ("[::1]:8123", ServeAddress("::1", 8123)),
    ("10.0.0.5", ServeAddress("10.0.0.5", 9090))])
def test_serve_addresses_default_to_loopback(text: str | None, expected: ServeAddress) -> None:
    assert parse_serve(text) == expected


@pytest.mark.parametrize("text", ["host:port", "70000", "1.2.3.4:65535"])
def test_bad_serve_addresses_are_refused(text: str) -> None:
    with pytest.raises(LiveViewError):
        parse_serve(text)


def test_live_view_serves_on_loopback_and_a_dropped_viewer_changes_nothing(tmp_path: Path) -> None:
    port = _free_port_pair()
    live = LiveView(ServeAddress(LOOPBACK, port))
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "job-live", timeline_for(JobClock("sim", lambda: 1.0)), live=live) as recorder:
        assert _listening(port + 1) == {"0100007F"}  # gRPC: 127.0.0.1 only
        recorder.event("before the viewer")
        with socket.create_connection((LOOPBACK, port + 1), timeout=5) as viewer:
            viewer.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n")  # a client that speaks, then vanishes
        recorder.event("after the viewer dropped")
        if live.viewer_error is None:
            assert _listening(port) == {"0100007F"}  # the web viewer: loopback too
            with urllib.request.urlopen(f"http://{LOOPBACK}:{port}/", timeout=10) as page:
                assert page.status == 200
    assert live.url.startswith(f"http://{LOOPBACK}:{port}/?url=rerun%2Bhttp")
    texts = [r["TextLog:text"][0] for r in rows(path, "/log/events")]
    assert texts == ["before the viewer", "after the viewer dropped"]
    assert not _listening(port) and not _listening(port + 1)
