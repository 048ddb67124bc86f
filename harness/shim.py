"""A link shim: a UDP or TCP proxy on 127.0.0.1 that drops, delays, jitters, duplicates and
reorders packets, reproducibly (``seed``).

From tests::

    with Shim("udp", target=("127.0.0.1", gcs_port), up=Impairment(drop=0.1, jitter_s=0.02),
              down=Impairment(drop=0.1, jitter_s=0.02), seed=1) as shim:
        fc = ["hil-fc", "--gcs", f"udpout:127.0.0.1:{shim.port}"]   # FC -> shim -> GCS
        ...
        shim.set(up=Impairment(drop=1.0))    # cut one direction at run time
        shim.counters()                      # per direction: packets in, out, dropped, ...

From the command line::

    python -m harness.shim udp --target 127.0.0.1:14550 --listen 127.0.0.1:14560 --drop 0.1 \\
        --jitter 0.02 --seed 1           # then hil-fc --gcs udpout:127.0.0.1:14560

``up`` is the direction from the peer that talks to the shim's port (the client) to the
target, ``down`` the way back. A *packet* is a datagram (UDP) or, on TCP, one MAVLink frame of
the stream (bytes that do not parse as frames are passed as they come): on TCP a drop loses a
whole frame, as a lossy radio or serial link does, and the receiver's parser resynchronizes.

Delay and jitter: each packet waits ``delay_s`` plus a uniform 0..``jitter_s``. On UDP, jitter
reorders packets naturally; on TCP the stream order is kept unless ``reorder`` says otherwise.
``reorder`` holds a packet back until the next one of its direction has gone. ``duplicate``
sends a packet twice. The TCP shim accepts a new client when the previous one closes (a
restarted flight controller reconnects through it).
"""

from __future__ import annotations

import argparse
import heapq
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

__all__ = ["Impairment", "Shim", "main"]

_MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class Impairment:
    """What happens to one direction's packets: probabilities 0..1 and times in s."""

    drop: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability (0..1)")
        if self.delay_s < 0 or self.jitter_s < 0:
            raise ValueError("delay and jitter must be >= 0")


@dataclass
class _Direction:
    imp: Impairment
    packets_in: int = 0
    packets_out: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    bytes_in: int = 0
    held: list = field(default_factory=list)  # reordering: packets waiting for the next one
    last_due: float = 0.0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("packets_in", "packets_out", "dropped",
                                              "duplicated", "reordered", "bytes_in")}  # fmt: skip


def _split_frames(buf: bytearray) -> list[bytes]:
    """Whole MAVLink frames (and non-MAVLink bytes) from the front of ``buf`` (consumed)."""
    out = []
    while buf:
        if buf[0] == 0xFD:
            if len(buf) < 3:
                break
            n = 12 + buf[1] + (13 if buf[2] & 1 else 0)
        elif buf[0] == 0xFE:
            if len(buf) < 2:
                break
            n = 8 + buf[1]
        else:
            k = 1
            while k < len(buf) and buf[k] not in (0xFD, 0xFE):
                k += 1
            n = k
        if len(buf) < n:
            break
        out.append(bytes(buf[:n]))
        del buf[:n]
    return out


class Shim:
    """A seeded impairing proxy (``kind`` ``"udp"`` or ``"tcp"``) to ``target``.

    Parameters
    ----------
    kind : str
        ``"udp"`` or ``"tcp"``.
    target : (host, port)
        Where packets from the client go.
    listen : (host, port)
        Where the shim listens (default 127.0.0.1 and a free port: see :attr:`port`).
    up, down : Impairment
        What happens client -> target and target -> client.
    seed : int
        Seed of every random choice.
    """

    def __init__(self, kind: str, target: tuple[str, int], *,
                 listen: tuple[str, int] = ("127.0.0.1", 0), up: Impairment | None = None,
                 down: Impairment | None = None, seed: int = 0) -> None:  # fmt: skip
        if kind not in ("udp", "tcp"):
            raise ValueError("kind is 'udp' or 'tcp'")
        self.kind = kind
        self.target = target
        self.rng = random.Random(seed)
        self.dirs = {"up": _Direction(up or Impairment()), "down": _Direction(down or Impairment())}
        self._queue: list = []  # (due, seq, sock, data, addr)
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.client_addr: tuple[str, int] | None = None
        self.connections = 0
        if kind == "udp":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(listen)
            self.upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.upstream.bind(("127.0.0.1", 0))
            self.upstream.setblocking(False)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind(listen)
            self.sock.listen(4)
            self.upstream = None
        self.sock.setblocking(False)
        for s in (self.sock, self.upstream):
            if s is not None:  # room for bursts while the forwarding thread waits for the GIL
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._client: socket.socket | None = None  # tcp
        self._server: socket.socket | None = None  # tcp, towards the target
        self._bufs = {"up": bytearray(), "down": bytearray()}

    @property
    def port(self) -> int:
        """The port the shim listens on."""
        return self.sock.getsockname()[1]

    def set(self, up: Impairment | None = None, down: Impairment | None = None) -> None:
        """Change the impairments at run time (e.g. ``Impairment(drop=1.0)`` cuts)."""
        with self._lock:
            if up is not None:
                self.dirs["up"].imp = up
            if down is not None:
                self.dirs["down"].imp = down

    def counters(self) -> dict[str, dict[str, int]]:
        """Per direction: packets_in, packets_out, dropped, duplicated, reordered, bytes_in."""
        with self._lock:
            return {k: d.as_dict() for k, d in self.dirs.items()}

    # ------------------------------------------------------------------ life cycle

    def start(self) -> Shim:
        """Start forwarding in a background thread."""
        self._thread = threading.Thread(target=self._run, name=f"shim-{self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        for s in (self.sock, self.upstream, self._client, self._server):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass

    def __enter__(self) -> Shim:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ forwarding

    def _schedule(self, direction: str, data: bytes, sock: socket.socket, addr) -> None:
        d = self.dirs[direction]
        now = time.monotonic()
        with self._lock:
            imp = d.imp
            d.packets_in += 1
            d.bytes_in += len(data)
            if self.rng.random() < imp.drop:
                d.dropped += 1
                return
            copies = 2 if self.rng.random() < imp.duplicate else 1
            d.duplicated += copies - 1
            if imp.reorder and self.rng.random() < imp.reorder and not d.held:
                d.reordered += 1
                d.held.append((data, sock, addr, copies))
                return
            due = now + imp.delay_s + self.rng.uniform(0.0, imp.jitter_s)
            if self.kind == "tcp":
                due = max(due, d.last_due)  # a stream keeps its order
            d.last_due = due
            packets = [(data, sock, addr, copies)] + d.held
            d.held = []
            for k, (pkt, s, a, n) in enumerate(packets):
                for _ in range(n):
                    self._seq += 1
                    heapq.heappush(self._queue, (due + k * 1e-6, self._seq, s, pkt, a,
                                                 direction))  # fmt: skip

    def _deliver_due(self) -> float:
        """Send what is due; return the wait until the next packet (s)."""
        now = time.monotonic()
        while True:
            with self._lock:
                if not self._queue or self._queue[0][0] > now:
                    return 0.01 if not self._queue else min(0.01, self._queue[0][0] - now)
                _, _, sock, data, addr, direction = heapq.heappop(self._queue)
                self.dirs[direction].packets_out += 1
            try:
                if addr is None:
                    sock.sendall(data)
                else:
                    sock.sendto(data, addr)
            except OSError:
                pass  # a peer that went away: the packet is lost, as on a real link

    def _run(self) -> None:
        while not self._stop.is_set():
            wait = self._deliver_due()
            socks = [self.sock]
            if self.kind == "udp":
                socks.append(self.upstream)
            else:
                socks += [s for s in (self._client, self._server) if s is not None]
            try:
                ready, _, _ = select.select(socks, [], [], max(0.0, wait))
            except (OSError, ValueError):
                time.sleep(0.005)
                continue
            for s in ready:
                if self.kind == "udp":
                    self._udp_read(s)
                else:
                    self._tcp_read(s)

    def _udp_read(self, s: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = s.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return
            except OSError:
                return
            if s is self.sock:
                self.client_addr = addr
                self._schedule("up", data, self.upstream, self.target)
            elif self.client_addr is not None:
                self._schedule("down", data, self.sock, self.client_addr)

    def _tcp_read(self, s: socket.socket) -> None:
        if s is self.sock:
            try:
                client, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            self._tcp_close()
            try:
                server = socket.create_connection(self.target, timeout=2.0)
            except OSError:
                client.close()
                return
            for c in (client, server):
                c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                c.setblocking(True)
                c.settimeout(2.0)
            self._client, self._server, self.client_addr = client, server, addr
            self.connections += 1
            self._bufs = {"up": bytearray(), "down": bytearray()}
            return
        direction = "up" if s is self._client else "down"
        other = self._server if direction == "up" else self._client
        try:
            data = s.recv(_MAX_DATAGRAM)
        except OSError:
            data = b""
        if not data:
            self._tcp_close()
            return
        buf = self._bufs[direction]
        buf += data
        for frame in _split_frames(buf):
            self._schedule(direction, frame, other, None)

    def _tcp_close(self) -> None:
        with self._lock:
            self._queue = [q for q in self._queue if q[2] not in (self._client, self._server)]
            heapq.heapify(self._queue)
        for c in (self._client, self._server):
            if c is not None:
                try:
                    c.close()
                except OSError:
                    pass
        self._client = self._server = None


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def main(argv: list[str] | None = None) -> int:
    """``python -m harness.shim udp|tcp --target HOST:PORT [--listen HOST:PORT] [impairments]``."""
    ap = argparse.ArgumentParser(prog="python -m harness.shim", description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=("udp", "tcp"))
    ap.add_argument("--target", required=True, type=_hostport, help="HOST:PORT to forward to")
    ap.add_argument("--listen", type=_hostport, default=("127.0.0.1", 0),
                    help="HOST:PORT to listen on (default 127.0.0.1 and a free port)")
    ap.add_argument("--drop", type=float, default=0.0, help="probability a packet is lost")
    ap.add_argument("--delay", type=float, default=0.0, help="fixed delay (s)")
    ap.add_argument("--jitter", type=float, default=0.0, help="extra uniform 0..J delay (s)")
    ap.add_argument("--duplicate", type=float, default=0.0, help="probability of a duplicate")
    ap.add_argument("--reorder", type=float, default=0.0,
                    help="probability a packet is held back behind the next one")
    ap.add_argument("--direction", choices=("both", "up", "down"), default="both",
                    help="which way the impairments apply (up: client to target)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, help="stop after this many seconds")
    a = ap.parse_args(argv)
    if a.listen[0] not in ("127.0.0.1", "localhost"):
        print("harness.shim: listens on loopback only", file=sys.stderr)
        return 2
    try:
        imp = Impairment(a.drop, a.delay, a.jitter, a.duplicate, a.reorder)
    except ValueError as exc:
        print(f"harness.shim: {exc}", file=sys.stderr)
        return 2
    up = imp if a.direction in ("both", "up") else Impairment()
    down = imp if a.direction in ("both", "down") else Impairment()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with Shim(a.kind, a.target, listen=a.listen, up=up, down=down, seed=a.seed) as shim:
        print(f"shim {a.kind} 127.0.0.1:{shim.port} -> {a.target[0]}:{a.target[1]} "
              f"up {up} down {down}", file=sys.stderr, flush=True)  # fmt: skip
        stop.wait(a.duration)
        print(f"shim counters: {shim.counters()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
