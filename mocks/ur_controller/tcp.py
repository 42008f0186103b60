"""A small threaded TCP listener that remembers its connections, so a fault can drop them all."""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable


class Listener:
    """Accept connections on ``(host, port)`` and serve each with ``handler(sock)`` in its own thread."""

    def __init__(self, host: str, port: int, handler: Callable[[socket.socket], None], name: str) -> None:
        self.host, self.port, self.name = host, port, name
        self._handler = handler
        self._server = socket.create_server((host, port), reuse_port=False, backlog=16)
        self._server.settimeout(0.2)
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept_loop, name=f"ur-fake-{name}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _accept_loop(self) -> None:
        while not self._closed.is_set():
            try:
                sock, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.add(sock)
            threading.Thread(target=self._serve, args=(sock,), name=f"ur-fake-{self.name}-conn",
                             daemon=True).start()

    def _serve(self, sock: socket.socket) -> None:
        try:
            self._handler(sock)
        except OSError:
            pass
        finally:
            with self._lock:
                self._conns.discard(sock)
            with contextlib.suppress(OSError):
                sock.close()

    def connection_count(self) -> int:
        with self._lock:
            return len(self._conns)

    def drop_all(self) -> int:
        """Close every open connection at once (the listener keeps accepting). Returns how many."""
        with self._lock:
            conns = list(self._conns)
        for sock in conns:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        return len(conns)

    def close(self) -> None:
        self._closed.set()
        with contextlib.suppress(OSError):
            self._server.close()
        self.drop_all()
