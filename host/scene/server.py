"""The meshcat server, bound to loopback, and tied to the life of the process that started it.

meshcat 0.3.2's own ``Visualizer()`` starts a server whose web server listens
on every interface (``app.listen(port)`` with no address) and survives a
SIGKILL of its parent. :class:`MeshcatServer` starts the same server code
(``meshcat.servers.zmqserver.ZMQWebSocketBridge``) in a child process of its
own, ``python -m hapticbox.host.scene.server``, which

* binds the web server (HTTP + websocket) to ``listen`` only, 127.0.0.1 by
  default, by giving tornado's ``listen`` the address, and binds the ZMQ
  command socket to 127.0.0.1 always (only this host's processes drive it);
* exits when its parent dies, however it dies: it reads its stdin, a pipe
  whose only writer is the parent, and leaves on end-of-file (the kernel
  closes the pipe when the parent exits, SIGKILL included); when started
  from the parent's main thread it also asks for SIGTERM at the parent's
  death (``prctl(PR_SET_PDEATHSIG)``, Linux), and it checks at start that
  the parent is still the one that started it;
* is also stopped by :meth:`MeshcatServer.close`, by ``atexit`` and on
  garbage collection.

``python -m hapticbox.host.scene.server --listen 127.0.0.1`` is the child
side; it prints ``zmq_url=...`` and ``web_url=...`` and serves.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import io
import ipaddress
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from typing import IO, Any

from hapticbox.common.errors import SceneError

LOOPBACK = "127.0.0.1"
_PR_SET_PDEATHSIG = 1


def url_host(host: str) -> str:
    """``host`` as it goes in a URL (IPv6 in brackets; a wildcard shown as loopback)."""
    if host in ("", "0.0.0.0"):
        return LOOPBACK
    if host == "::":
        return "[::1]"
    try:
        if ipaddress.ip_address(host).version == 6:
            return f"[{host}]"
    except ValueError:
        pass
    return host


def check_listen(host: str) -> None:
    """Refuse a ``listen`` host that does not resolve (before any process starts)."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        family, _, _, _, addr = infos[0]
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind(addr)
    except (OSError, UnicodeError, IndexError) as e:
        raise SceneError(f"--listen {host!r}: not an address of this host ({e})") from None


class MeshcatServer:
    """A meshcat server in a child process; :meth:`start`, :meth:`visualizer`, :meth:`close`."""

    def __init__(
        self, listen: str = LOOPBACK, port: int | None = None, *, startup_timeout: float = 20.0
    ) -> None:
        check_listen(listen)
        self.listen = listen
        self.port = port
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self.zmq_url = ""
        self.web_url = ""
        self._log: IO[bytes] | None = None
        self._sockets: list[Any] = []

    # --- life ------------------------------------------------------------------
    def start(self) -> MeshcatServer:
        if self.proc is not None:
            return self
        cmd = [
            sys.executable,
            "-u",
            "-m",
            "hapticbox.host.scene.server",
            "--listen",
            self.listen,
            "--parent-pid",
            str(os.getpid()),
        ]
        if self.port is not None:
            cmd += ["--port", str(self.port)]
        if threading.current_thread() is threading.main_thread():
            # PDEATHSIG fires when the *thread* that forked exits: only safe from the main thread
            cmd.append("--pdeathsig")
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - the child's stderr, kept while it runs
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,  # a terminal's Ctrl-C goes to us; we stop the server
        )
        atexit.register(self.close)
        try:
            self.zmq_url, self.web_url = self._read_urls()
        except BaseException:
            self.close()
            raise
        assert self.proc.stdout is not None
        threading.Thread(target=self._drain, args=(self.proc.stdout,), daemon=True).start()
        return self

    def _read_urls(self) -> tuple[str, str]:
        assert self.proc is not None
        assert self.proc.stdout is not None
        out = self.proc.stdout
        found: dict[str, str] = {}
        deadline = time.monotonic() + self.startup_timeout
        buf = b""
        with selectors.DefaultSelector() as sel:
            sel.register(out, selectors.EVENT_READ)
            while len(found) < 2:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SceneError(
                        f"meshcat server gave no URL within {self.startup_timeout:g} s{self._stderr()}"
                    )
                if not sel.select(timeout=min(left, 0.5)):
                    if self.proc.poll() is not None:
                        break
                    continue
                chunk = os.read(out.fileno(), 4096)
                if not chunk:
                    break
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    key, sep, value = line.decode("utf-8", "replace").strip().partition("=")
                    if sep and key in ("zmq_url", "web_url"):
                        found[key] = value
        if len(found) < 2:
            code = self.proc.poll()
            raise SceneError(f"meshcat server exited (code {code}) before it served{self._stderr()}")
        return found["zmq_url"], found["web_url"]

    def _stderr(self) -> str:
        if self._log is None:
            return ""
        with contextlib.suppress(OSError, ValueError):
            self._log.seek(0)
            text = self._log.read().decode("utf-8", "replace").strip()
            if text:
                return ":\n" + "\n".join(text.splitlines()[-15:])
        return ""

    @staticmethod
    def _drain(stream: IO[bytes]) -> None:
        with contextlib.suppress(OSError, ValueError):
            while stream.read(4096):
                pass

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        """Stop the server: close its stdin (it leaves), then SIGTERM, then SIGKILL."""
        for s in self._sockets:
            with contextlib.suppress(Exception):
                s.close(linger=0)
        self._sockets.clear()
        proc = self.proc
        if proc is None:
            return
        self.proc = None
        with contextlib.suppress(OSError, ValueError):
            if proc.stdin is not None:
                proc.stdin.close()
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if sig is not None:
                with contextlib.suppress(OSError):
                    proc.send_signal(sig)
            try:
                proc.wait(timeout=2.0)
                break
            except subprocess.TimeoutExpired:
                continue
        with contextlib.suppress(OSError, ValueError):
            if proc.stdout is not None:
                proc.stdout.close()
        if self._log is not None:
            with contextlib.suppress(OSError):
                self._log.close()
            self._log = None
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)

    def __enter__(self) -> MeshcatServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # --- clients -----------------------------------------------------------------
    def visualizer(self, timeout: float = 5.0) -> Any:
        """A ``meshcat.Visualizer`` connected to this server (commands time out after ``timeout``)."""
        if not self.alive():
            raise SceneError("meshcat server is not running")
        import zmq
        from hapticbox.host.scene.offline import import_meshcat

        meshcat = import_meshcat()
        ViewerWindow = meshcat.visualizer.ViewerWindow

        with contextlib.redirect_stdout(io.StringIO()):  # ViewerWindow prints the URL itself
            window = ViewerWindow(zmq_url=self.zmq_url, start_server=False, server_args=[])
        sock = window.zmq_socket
        ms = int(timeout * 1000)
        sock.setsockopt(zmq.RCVTIMEO, ms)
        sock.setsockopt(zmq.SNDTIMEO, ms)
        sock.setsockopt(zmq.LINGER, 0)
        self._sockets.append(sock)
        return meshcat.Visualizer(window=window)


# --------------------------------------------------------------------------- the child
def _set_pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _exit_on_eof() -> None:
    with contextlib.suppress(OSError, ValueError):
        while sys.stdin.buffer.read(4096):
            pass
    os._exit(0)


def _serve(listen: str, port: int | None) -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        from meshcat.servers import zmqserver

    import zmq
    from tornado.websocket import WebSocketClosedError

    class Bridge(zmqserver.ZMQWebSocketBridge):  # type: ignore[misc]
        def forward_to_websockets(self, frames: Sequence[bytes]) -> None:
            # A browser that went away abruptly (a killed tab: TCP reset) leaves its
            # websocket closing but still in the pool until tornado runs its on_close;
            # meshcat's own loop then raises WebSocketClosedError out of handle_zmq, the
            # command is never answered, the client's next request times out and
            # `hbox view` gave up ("scene update failed: Again"). Skip such a socket:
            # its on_close removes it from the pool.
            _, _, data = frames
            for ws in list(self.websocket_pool):
                with contextlib.suppress(WebSocketClosedError):
                    ws.write_message(data, binary=True)

        def handle_zmq(self, frames: Sequence[Any]) -> None:
            # A REP socket must answer every request, or it never takes another one.
            try:
                super().handle_zmq(frames)
            except Exception as e:
                print(f"scene server: command {bytes(frames[0])[:40]!r} failed: {e!r}", file=sys.stderr)
                with contextlib.suppress(zmq.ZMQError):
                    self.zmq_socket.send(b"error: " + repr(e).encode()[:200])

        def make_app(self) -> Any:
            app = super().make_app()
            tornado_listen = app.listen

            def listen_here(port: int, **kwargs: Any) -> Any:
                return tornado_listen(port, address=listen, **kwargs)

            app.listen = listen_here
            return app

    # host: the ZMQ command socket binds here (loopback); the web server binds to `listen`
    bridge = Bridge(host=LOOPBACK, port=port)
    bridge.web_url = f"http://{url_host(listen)}:{bridge.fileserver_port}/static/"
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    bridge.run()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="meshcat server bound to one address, dying with its parent")
    ap.add_argument("--listen", default=LOOPBACK, help="web server address (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=None, help="web server port (default: 7000 or next free)")
    ap.add_argument("--parent-pid", type=int, default=None, help="exit if the parent is not this process")
    ap.add_argument("--pdeathsig", action="store_true", help="SIGTERM when the parent dies (Linux)")
    args = ap.parse_args(argv)
    if args.pdeathsig:
        _set_pdeathsig(signal.SIGTERM)
    if args.parent_pid is not None and os.getppid() != args.parent_pid:
        return 0  # the parent died before we got here
    threading.Thread(target=_exit_on_eof, name="parent-watch", daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    _serve(args.listen, args.port)
    return 0


if __name__ == "__main__":
    sys.exit(main())
