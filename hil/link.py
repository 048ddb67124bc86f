"""One MAVLink 2 link on any pymavlink connection string, with counters and lost-link detection.

The transport is opened by ``pymavlink.mavutil.mavlink_connection``, so the grammar is exactly
mavutil's: ``tcp:HOST:PORT`` (client), ``tcpin:HOST:PORT`` (server), ``udpin:HOST:PORT``,
``udpout:HOST:PORT``, ``udp:...``, or a serial device (``/dev/ttyUSB0`` with ``baud``, or
``/dev/ttyUSB0,921600``). An empty host (``tcpin::4560``) binds 127.0.0.1, as does every socket
this module opens unless an address is named.

:class:`Link` then reads the raw bytes from mavutil's socket or serial port itself and decodes
them with its own ``MAVLink.parse_buffer``: mavutil's own ``recv`` paths cannot be used because
its ``tcp:`` client prints "EOF on TCP socket" forever without raising after the server closes,
and its ``tcpin:`` server never notices a client that closed cleanly. Here both are detected: the
client reconnects every ``reconnect_interval_s``, the server accepts the next client.

Every frame is accounted for in :meth:`Link.counters`: accepted, or dropped as ``bad_crc``,
``malformed`` (truncated, bad header), ``unknown_id``, ``invalid`` (a field NaN/Inf/out of
range, see :func:`hil.wire.validate`), ``wrong_sysid``, or, on a link with a signing key,
``unsigned`` and ``bad_signature``. After a bad frame the parser re-scans from the byte after
its start, so a truncated frame does not swallow the good frame behind it.

MAVLink 2 signing (``signing_key``, 32 bytes): every frame sent is signed, and only frames with
a valid signature and a fresh timestamp are used. The signature is checked before the replay
timestamp of its stream is advanced (pymavlink advances it first, so a forged frame with a
future timestamp would lock the real ground station out), and the timestamp is taken only when
the frame is admitted, in stream order, so that the re-scan behind a bad frame does not make
the good frames there replays of themselves. :func:`read_signing_key` reads a key
file; the key is never logged.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import select
import socket
import time
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from hil.codec import Codec, codec_for, decode_frames  # noqa: E402
from hil.wire import mavlink2, validate  # noqa: E402

__all__ = ["Link", "LinkError", "listen_url", "read_signing_key"]

log = logging.getLogger(__name__)

_MAGICS = (mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2)
_PARSER_IDLE_LENGTH = mavlink2.HEADER_LEN_V1 + 2
_READ_SIZE = 65536
_TX_BUFFER_MAX = 256 * 1024  # bytes queued on a stream socket before new frames are dropped
_UDP_DATAGRAM_MAX = 1400  # bytes of frames in one corked UDP datagram (below Ethernet's MTU)
_UDP_PEER_TIMEOUT_S = 30.0
_CONNECT_TIMEOUT_S = 2.0
_ACCEPT_INTERVAL_S = 0.1  # tcpin with a client: how often to look for a replacing client

COUNTER_NAMES = (
    "rx_bytes",
    "rx_frames",
    "drop_bad_crc",
    "drop_malformed",
    "drop_unknown_id",
    "drop_invalid",
    "drop_wrong_sysid",
    "drop_unsigned",
    "drop_bad_signature",
    "garbage_bytes",
    "tx_frames",
    "tx_bytes",
    "tx_dropped",
    "connects",
    "disconnects",
    "connect_failures",
)


class LinkError(RuntimeError):
    """A connection string that names no live transport, or a socket that cannot be opened."""


def _normalize_url(url: str) -> str:
    """Bind 127.0.0.1 where the connection string leaves the host empty."""
    for prefix in ("tcpin:", "udpin:", "udp:", "tcp:", "udpout:"):
        if url.startswith(prefix) and url[len(prefix) :].startswith(":"):
            return f"{prefix}127.0.0.1{url[len(prefix):]}"
    return url


SIGNING_KEY_LEN = 32
_SIGNATURE_MAX_AGE = 6000 * 1000  # a new stream may be 1 min behind (10 us units, as pymavlink)
_LISTEN_PREFIXES = ("tcpin:", "udpin:", "udp:")


def listen_url(url: str, bind: str | None = None) -> str:
    """The connection string a listener opens, with the ``--bind`` rule applied.

    A listener (``tcpin:``, ``udpin:``) with an empty host binds ``bind`` (default 127.0.0.1).
    A listener that names a host that is not loopback is refused unless ``bind`` names the same
    host: opening a port to the network takes an explicit ``--bind``. Other strings (clients,
    serial devices) are returned unchanged.

    Raises
    ------
    ValueError
        If the string would listen beyond loopback without ``bind`` saying so.
    """
    for prefix in _LISTEN_PREFIXES:
        if not url.startswith(prefix):
            continue
        host, sep, port = url[len(prefix) :].rpartition(":")
        if not sep:
            return url
        if not host:
            return f"{prefix}{bind or '127.0.0.1'}:{port}"
        if bind is not None and host == bind:
            return url
        if host in ("0.0.0.0", "::", "") or not _is_loopback(host):
            raise ValueError(
                f"{url!r} listens on {host}, beyond loopback: pass --bind {host} to open it "
                "(anyone who can reach that address can then talk to this process)"
            )
        return url
    return url


def read_signing_key(path: str | os.PathLike) -> bytes:
    """A MAVLink 2 signing key from a file: 32 raw bytes, or 64 hex digits (one line).

    Raises
    ------
    ValueError
        If the file holds anything else (the message never quotes the contents).
    """
    raw = open(path, "rb").read()  # noqa: SIM115 - small file, closed by refcount
    if len(raw) == SIGNING_KEY_LEN:
        key = raw
    else:
        text = raw.strip()
        try:
            key = bytes.fromhex(text.decode("ascii")) if len(text) == 2 * SIGNING_KEY_LEN else b""
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != SIGNING_KEY_LEN:
            raise ValueError(
                f"{path}: a signing key is {SIGNING_KEY_LEN} raw bytes or "
                f"{2 * SIGNING_KEY_LEN} hex digits (file has {len(raw)} bytes)"
            )
    mode = os.stat(path).st_mode
    if mode & 0o077:
        log.warning("signing key file %s is readable by other users (chmod 600 it)", path)
    return key


def key_fingerprint(key: bytes) -> str:
    """A short, non-reversible name of a key for log lines (first 8 hex of its SHA-256)."""
    return hashlib.sha256(b"saucer-hil key id" + key).hexdigest()[:8]


def _is_loopback(host: str) -> bool:
    try:
        return socket.gethostbyname(host).startswith("127.")
    except OSError:
        return False


class Link:
    """A MAVLink 2 link: ``send(msg)``, non-blocking ``poll(timeout)``, counters, liveness.

    Parameters
    ----------
    url : str
        pymavlink connection string (see module docstring).
    baud : int
        Serial baud rate (ignored for sockets).
    source_system, source_component : int
        MAVLink ids stamped on sent frames.
    accept_sysid : callable, optional
        ``accept_sysid(sysid) -> bool``; frames from other systems are dropped as
        ``wrong_sysid``. Default: accept all.
    validator : callable, optional
        ``validator(msg) -> reason | None``; default :func:`hil.wire.validate`.
    timeout_s : float
        Silence (s, wall clock) after which the link counts as lost.
    reconnect_interval_s : float
        Time between reconnection attempts of a ``tcp:`` client or a serial port (s).
    name : str, optional
        Name used in log lines (default: the url).
    on_invalid : callable, optional
        ``on_invalid(msg, reason)`` for each message the validator refused (still dropped), so
        that a lockstep peer can be answered without using the message; also called for
        unsigned (reason ``"unsigned"``) and badly signed (``"bad signature"``) messages.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: sign every frame sent, use only validly signed frames.

    Raises
    ------
    LinkError
        If the string names a file or log, or a server socket cannot be bound.
    """

    #: decode whole, valid, unsigned MAVLink 2 frames with :mod:`hil.codec` (False: pymavlink's
    #: parser for every byte; the two give the same messages and counters, tests/test_codec.py)
    fast_decode = True

    def __init__(
        self,
        url: str,
        *,
        baud: int = 115200,
        source_system: int = 1,
        source_component: int = 1,
        accept_sysid: Callable[[int], bool] | None = None,
        validator: Callable[[Any], str | None] | None = validate,
        timeout_s: float = 1.0,
        reconnect_interval_s: float = 0.5,
        name: str | None = None,
        on_invalid: Callable[[Any, str], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.url = _normalize_url(url)
        self.name = name or self.url
        self.baud = baud
        self.accept_sysid = accept_sysid
        self.validator = validator
        self.on_invalid = on_invalid
        self.timeout_s = timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.mav = mavlink2.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.signing = signing_key is not None
        if signing_key is not None:
            self._setup_signing(bytes(signing_key))
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self.drop_reasons: dict[str, str] = {}  # last reason seen per drop kind
        self._conn: Any = None
        self._kind = ""
        self._client: socket.socket | None = None  # tcpin: the accepted client
        self._udp_dest: tuple[str, int] | None = None  # udpout: where frames go
        self._udp_peers: dict[tuple[str, int], float] = {}  # udpin: who spoke, when
        self._tx = bytearray()
        self._udp_batch = bytearray()  # corked UDP frames, sent as one datagram at flush
        self._udp_frames = 0
        self._corked = False  # stream links: hold frames until flush() (one write per batch)
        self._last_rx = -math.inf
        self._next_connect = 0.0
        self._next_accept = 0.0
        self._alive_logged = False
        self._pos = 0  # stream offset of the next parser item, for bad-region accounting
        self._region: tuple[int, str] | None = None  # (end offset, kind) of a bad region
        self.peer: Any = None
        self._open(first=True)

    # ------------------------------------------------------------------ signing

    def _setup_signing(self, key: bytes) -> None:
        if len(key) != SIGNING_KEY_LEN:
            raise LinkError(f"{self.name}: a signing key is {SIGNING_KEY_LEN} bytes")
        sig = self.mav.signing
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.link_id = 0
        # Decode unsigned and badly signed frames (the parser would only raise): _classify
        # then drops and counts them, and lets the owner answer a refused command.
        sig.allow_unsigned_callback = lambda _mav, _msg_id: True
        sig.timestamp = max(0, int((time.time() - 1420070400) * 100_000))  # 10 us since 2015
        self.mav.check_signature = self._check_signature
        log.info("%s: MAVLink 2 signing on (key %s)", self.name, key_fingerprint(key))

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """The signature alone (pymavlink's parser calls this; it must not change any state).

        The replay timestamp is taken in :meth:`_fresh_timestamp`, when the frame is admitted:
        after a bad frame the parser re-scans the bytes behind it and parses the frames there
        a second time, and a timestamp taken on the first parse would refuse them as replays.
        """
        h = hashlib.sha256()
        h.update(self.mav.signing.secret_key)
        h.update(msgbuf[:-6])
        return h.digest()[:6] == bytes(msgbuf[-6:])

    def _fresh_timestamp(self, m: Any) -> bool:
        """Take a validly signed frame's timestamp if it is newer than its stream's last one
        (and, for a stream not heard before, less than a minute behind the link's clock)."""
        sig = self.mav.signing
        msgbuf = m._msgbuf
        tlow, thigh = self.mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], m.get_srcSystem(), m.get_srcComponent())
        last = sig.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # replayed or reordered
        if last is None and timestamp + _SIGNATURE_MAX_AGE < sig.timestamp:
            return False  # a new stream from more than a minute ago
        sig.stream_timestamps[stream] = timestamp
        sig.timestamp = max(sig.timestamp, timestamp)
        return True

    # ------------------------------------------------------------------ opening and closing

    def _open(self, first: bool = False) -> None:
        url = self.url
        stream_client = url.startswith("tcp:") or not (":" in url and not url.startswith("/"))
        previous = socket.getdefaulttimeout()
        try:
            socket.setdefaulttimeout(_CONNECT_TIMEOUT_S)
            conn = mavutil.mavlink_connection(
                url, baud=self.baud, retries=0, source_system=self.mav.srcSystem,
                source_component=self.mav.srcComponent, autoreconnect=False,
            )  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - any failure of the transport
            if first and not stream_client:
                raise LinkError(f"{self.name}: cannot open: {exc}") from exc
            self._counts["connect_failures"] += 1
            if first or self._counts["connect_failures"] in (1, 10) or (
                self._counts["connect_failures"] % 100 == 0
            ):
                log.info("%s: not connected (%s), retrying", self.name, exc)
            self._conn = None
            self._next_connect = time.monotonic() + self.reconnect_interval_s
            return
        finally:
            socket.setdefaulttimeout(previous)
        kind = type(conn).__name__
        if kind not in ("mavtcp", "mavtcpin", "mavudp", "mavserial"):
            conn.close()
            raise LinkError(f"{self.name}: not a live link ({kind}); use tcp, tcpin, udp, serial")
        self._conn = conn
        self._kind = kind
        if kind == "mavudp":
            if conn.udp_server:
                self._kind = "udpin"
            else:
                self._kind = "udpout"
                self._udp_dest = conn.destination_addr
                if _is_loopback(conn.destination_addr[0]):
                    conn.port.bind(("127.0.0.1", 0))
        elif kind == "mavtcp":
            self._kind = "tcp"
            conn.port.setblocking(False)
        elif kind == "mavtcpin":
            self._kind = "tcpin"
        else:
            self._kind = "serial"
        if self._kind in ("tcp", "serial", "udpout", "udpin"):
            self._on_connect()
        log.info("%s: opened (%s)", self.name, self._kind)

    def _on_connect(self) -> None:
        self._counts["connects"] += 1
        self._reset_parser()

    def _on_disconnect(self, why: str) -> None:
        self._counts["disconnects"] += 1
        self._flush_parser_at_eof()
        self._tx.clear()
        log.warning("%s: disconnected (%s)", self.name, why)
        if self._kind == "tcpin":
            if self._client is not None:
                self._client.close()
            self._client = None
            self.peer = None
            return
        try:
            self._conn.close()
        except Exception:  # noqa: BLE001
            pass
        self._conn = None
        self._next_connect = time.monotonic() + self.reconnect_interval_s

    def close(self) -> None:
        """Close the transport (idempotent)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:  # noqa: BLE001
                pass
            self._conn = None

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ state

    @property
    def kind(self) -> str:
        """Transport: ``tcp``, ``tcpin``, ``udpin``, ``udpout`` or ``serial``."""
        return self._kind

    @property
    def connected(self) -> bool:
        """True if bytes can flow now (a tcpin server needs a client for that)."""
        if self._conn is None:
            return False
        if self._kind == "tcpin":
            return self._client is not None
        return True

    def silence_s(self) -> float:
        """Wall-clock seconds since the last accepted message (inf if none yet)."""
        return time.monotonic() - self._last_rx

    def is_alive(self) -> bool:
        """True if connected and a valid message arrived within ``timeout_s``."""
        return self.connected and self.silence_s() <= self.timeout_s

    @property
    def connects(self) -> int:
        """How many times the link connected (a new client of a server counts): a change
        means the peer may be a new one."""
        return self._counts["connects"]

    def counters(self) -> dict[str, int]:
        """Copy of the frame and connection counters (see ``COUNTER_NAMES``)."""
        return dict(self._counts)

    def log_counters(self, level: int = logging.INFO) -> None:
        """Log the counters on one line."""
        parts = " ".join(f"{k}={v}" for k, v in self._counts.items() if v)
        log.log(level, "%s: %s", self.name, parts or "no traffic")

    # ------------------------------------------------------------------ sending

    def send(self, msg: Any) -> bool:
        """Encode and send one message; False if it could not be queued (counted)."""
        codec = None if self.signing else codec_for(msg.get_msgId())
        if codec is not None:
            return self.send_fields(codec, codec.fields_of(msg))
        try:
            self.mav.send(msg)
        except Exception as exc:  # noqa: BLE001 - a bad field must not take the process down
            self._counts["tx_dropped"] += 1
            log.error("%s: cannot send %s: %s", self.name, msg.get_type(), exc)
            return False
        return True

    def send_fields(self, codec: Codec, fields: tuple | list) -> bool:
        """Send one message given as its codec and fields (the order of pymavlink's
        constructor), without building a message object: the hot path of the simulator link.
        The same frame as ``send(codec.cls(*fields))``; False if it could not be queued."""
        if self.signing:
            return self.send(codec.cls(*fields))
        mav = self.mav
        try:
            frame = codec.encode(fields, mav.seq, mav.srcSystem, mav.srcComponent)
        except Exception as exc:  # noqa: BLE001 - a bad field must not take the process down
            self._counts["tx_dropped"] += 1
            log.error("%s: cannot send %s: %s", self.name, codec.name, exc)
            return False
        self.write(frame)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return True

    def write(self, buf: bytes | bytearray) -> None:
        """Transport write, called by ``self.mav.send`` (the MAVLink object's file)."""
        if not self.connected:
            self._counts["tx_dropped"] += 1
            return
        kind = self._kind
        if kind in ("udpout", "udpin"):
            if not self._corked:
                self._send_datagram(buf, 1)
                return
            # corked: several frames per datagram, as PX4 batches its UDP output (MAVLink
            # parsers take a datagram as a byte stream); none larger than an Ethernet payload
            if self._udp_frames and len(self._udp_batch) + len(buf) > _UDP_DATAGRAM_MAX:
                self._flush_datagram()
            self._udp_batch += buf
            self._udp_frames += 1
            return
        try:
            if kind in ("tcp", "tcpin"):
                if len(self._tx) > _TX_BUFFER_MAX:
                    self._counts["tx_dropped"] += 1
                    return
                self._tx += buf
                if not self._corked:
                    self._flush_tx()
            else:
                self._conn.port.write(bytes(buf))
        except (BlockingIOError, InterruptedError):
            self._counts["tx_dropped"] += 1
            return
        except OSError as exc:
            self._counts["tx_dropped"] += 1
            self._on_disconnect(f"write: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - pyserial raises its own exceptions
            self._counts["tx_dropped"] += 1
            self._on_disconnect(f"write: {exc}")
            return
        self._counts["tx_frames"] += 1
        self._counts["tx_bytes"] += len(buf)

    def _send_datagram(self, data: bytes | bytearray, frames: int) -> None:
        """One UDP datagram of ``frames`` whole frames to the peer(s); counted either way."""
        try:
            if self._kind == "udpout":
                self._conn.port.sendto(data, self._udp_dest)
            else:
                now = time.monotonic()
                peers = [a for a, t in self._udp_peers.items() if now - t < _UDP_PEER_TIMEOUT_S]
                if not peers and self._udp_peers:
                    peers = [max(self._udp_peers, key=self._udp_peers.get)]
                if not peers:
                    self._counts["tx_dropped"] += frames
                    return
                for addr in peers:
                    self._conn.port.sendto(data, addr)
        except OSError:  # incl. BlockingIOError: a full socket buffer drops, as UDP does
            self._counts["tx_dropped"] += frames
            return
        self._counts["tx_frames"] += frames
        self._counts["tx_bytes"] += len(data)

    def _flush_datagram(self) -> None:
        if self._udp_frames:
            data, frames = bytes(self._udp_batch), self._udp_frames
            self._udp_batch.clear()
            self._udp_frames = 0
            if self.connected:
                self._send_datagram(data, frames)
            else:
                self._counts["tx_dropped"] += frames

    def _stream_socket(self) -> socket.socket | None:
        if self._kind == "tcpin":
            return self._client
        if self._kind == "tcp" and self._conn is not None:
            return self._conn.port
        return None

    def cork(self) -> None:
        """Hold the frames sent until :meth:`flush`, so that a batch of messages (one sensor
        period, one turn of telemetry) leaves in one write: one stream write on TCP, datagrams
        of up to ``_UDP_DATAGRAM_MAX`` bytes of whole frames on UDP. (Serial links write at
        once.)"""
        self._corked = True

    def flush(self) -> None:
        """Send what :meth:`cork` held, and stop holding."""
        self._corked = False
        if self._udp_frames:
            self._flush_datagram()
        self._flush_tx()

    def _flush_tx(self) -> None:
        sock = self._stream_socket()
        while self._tx and sock is not None:
            try:
                sent = sock.send(self._tx)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # the peer reset or closed: a lost link, never a crash
                self._counts["tx_dropped"] += 1
                self._on_disconnect(f"write: {exc}")
                return
            if sent <= 0:
                return
            del self._tx[:sent]

    # ------------------------------------------------------------------ receiving

    def poll(self, timeout: float = 0.0, spin_s: float = 0.0) -> list[Any]:
        """Validated messages that arrived, waiting at most ``timeout`` s for the first one.

        ``spin_s``: busy-poll that long before blocking in ``select`` (a lockstep peer's
        answer is due within a few hundred microseconds; waking from ``select`` adds tens).

        Never raises on network input: bad frames are counted and dropped. Handles
        reconnection (``tcp:``, serial) and new clients (``tcpin:``) on the way.
        """
        now = time.monotonic()
        deadline = now + max(0.0, timeout)
        spin_end = now + spin_s
        out: list[Any] = []
        while True:
            self._maintain()
            self._read_available(out)
            now = time.monotonic()
            remaining = deadline - now
            if out or remaining <= 0:
                return out
            if now < spin_end:
                continue
            fds = self._wait_fds()
            if not fds:
                time.sleep(min(remaining, 0.05))
                continue
            try:
                select.select(fds, [], [], remaining)
            except (OSError, ValueError):
                time.sleep(min(remaining, 0.01))

    def _wait_fds(self) -> list[Any]:
        if self._conn is None:
            return []
        if self._kind == "tcpin":
            fds = [self._conn.listen]
            if self._client is not None:
                fds.append(self._client)
            return fds
        if self._kind == "serial":
            return [self._conn.fd] if self._conn.fd is not None else []
        return [self._conn.port]

    def _maintain(self) -> None:
        now = time.monotonic()
        if self._conn is None:
            if now >= self._next_connect:
                self._open()
            return
        if self._kind == "tcpin" and (self._client is None or now >= self._next_accept):
            # with a client, look for a replacing one ten times a second, not every poll
            self._next_accept = now + _ACCEPT_INTERVAL_S
            self._accept()
        if self._tx:
            self._flush_tx()
        alive = self.is_alive()
        if alive != self._alive_logged:
            self._alive_logged = alive
            if alive:
                log.info("%s: link up", self.name)
            elif self.connected:
                log.warning("%s: link lost (silent %.1f s)", self.name, self.silence_s())

    def _accept(self) -> None:
        while True:
            try:
                client, addr = self._conn.listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.error("%s: accept failed: %s", self.name, exc)
                return
            if self._client is not None:
                log.warning("%s: new client %s replaces %s", self.name, addr, self.peer)
                self._on_disconnect("replaced by a new client")
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client
            self.peer = addr
            self._on_connect()
            log.info("%s: client %s connected", self.name, addr)

    def _read_available(self, out: list[Any]) -> None:
        if not self.connected:
            return
        for _ in range(64):  # bounded, so a flood cannot starve the caller
            try:
                if self._kind in ("tcp", "tcpin"):
                    sock = self._stream_socket()
                    data = sock.recv(_READ_SIZE)
                    if not data:
                        self._on_disconnect("EOF")
                        return
                elif self._kind in ("udpin", "udpout"):
                    data, addr = self._conn.port.recvfrom(_READ_SIZE)
                    self._note_udp_peer(addr)
                else:
                    waiting = self._conn.port.in_waiting
                    if not waiting:
                        return
                    data = self._conn.port.read(waiting)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP from a udpout peer that is not listening
                return
            except OSError as exc:
                self._on_disconnect(f"read: {exc}")
                return
            except Exception as exc:  # noqa: BLE001 - pyserial's SerialException
                self._on_disconnect(f"read: {exc}")
                return
            if not data:
                return
            self._counts["rx_bytes"] += len(data)
            self._feed(data, out)
            if len(data) < _READ_SIZE and self._kind in ("tcp", "tcpin"):
                return  # the stream's buffer is drained (a second recv would only raise)

    def _note_udp_peer(self, addr: tuple[str, int]) -> None:
        self.peer = addr
        if self._kind == "udpin":
            self._udp_peers[addr] = time.monotonic()
        elif addr != self._udp_dest:
            # Answer the ground station on whatever address it sent from (as PX4 does).
            log.info("%s: peer answers from %s, sending there", self.name, addr)
            self._udp_dest = addr

    # ------------------------------------------------------------------ parsing

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = _PARSER_IDLE_LENGTH
        self._pos = 0
        self._region = None

    def _flush_parser_at_eof(self) -> None:
        leftover = self.mav.buf_len()
        if self._region is not None:
            self._drop(self._region[1], "region open at end of stream")
        elif leftover and self.mav.buf[self.mav.buf_index] in _MAGICS:
            self._drop("malformed", f"truncated frame at end of stream ({leftover} bytes)")
        self._reset_parser()

    def _drop(self, kind: str, reason: str) -> None:
        self._counts["drop_" + kind] += 1
        self.drop_reasons[kind] = reason
        log.debug("%s: dropped (%s) %s", self.name, kind, reason)

    def _feed(self, data: bytes, out: list[Any]) -> None:
        if self.fast_decode and not self.signing and self._region is None and (
            self.mav.buf_len() == 0
        ):
            # Fast path: whole, valid, unsigned MAVLink 2 frames of known messages, decoded by
            # hil.codec; from the first byte it does not take, pymavlink's parser (below).
            msgs, taken = decode_frames(data)
            for m in msgs:
                self._pos += len(m._msgbuf)
                self._admit(m, m.get_type(), out)
            if taken == len(data):
                return
            data = data[taken:]
        items = self.mav.parse_buffer(data)
        while items:
            items = self._classify(items, out)

    def _classify(self, items: list[Any], out: list[Any]) -> list[Any] | None:
        """Account for parsed items in order; on a bad frame, re-scan and return the new items."""
        for k, m in enumerate(items):
            start = self._pos
            kind = m.get_type()
            if kind == "BAD_DATA":
                if m.data and m.data[0] in _MAGICS:
                    self._open_region(start, len(m.data), m.reason)
                    return self._rescan(m, items[k + 1 :])
                self._counts["garbage_bytes"] += len(m.data)
                self._pos += len(m.data)
                continue
            length = len(m._msgbuf)
            if kind.startswith("UNKNOWN_"):
                if not self._next_byte_is_boundary(items, k):
                    self._open_region(start, length, "unknown id with no frame behind it")
                    return self._rescan(m, items[k + 1 :])
                self._close_region(start)
                self._pos += length
                self._drop("unknown_id", kind)
                continue
            self._close_region(start)
            self._pos += length
            self._admit(m, kind, out)
        return None

    def _admit(self, m: Any, kind: str, out: list[Any]) -> None:
        """The checks of a well-framed message: system id, signature, fields; then ``out``."""
        sysid = m.get_srcSystem()
        if self.accept_sysid is not None and not self.accept_sysid(sysid):
            self._drop("wrong_sysid", f"{kind} from system {sysid}")
            return
        if self.signing:
            why = detail = None
            if not m.get_signed():
                signed = bool(m._header.incompat_flags & mavlink2.MAVLINK_IFLAG_SIGNED)
                why = detail = "bad signature" if signed else "unsigned"
            elif not self._fresh_timestamp(m):
                why, detail = "bad signature", "replayed or stale timestamp"
            if why is not None:
                self._drop(why.replace(" ", "_"), f"{kind} from system {sysid}: {detail}")
                if self.on_invalid is not None:
                    self.on_invalid(m, why)
                return
        if self.validator is not None:
            try:
                reason = self.validator(m)
            except Exception as exc:  # noqa: BLE001 - a validator bug must not crash us
                reason = f"validator failed: {exc}"
            if reason is not None:
                self._drop("invalid", f"{kind}: {reason}")
                if self.on_invalid is not None:
                    self.on_invalid(m, reason)
                return
        self._counts["rx_frames"] += 1
        self._last_rx = time.monotonic()
        out.append(m)

    def _next_byte_is_boundary(self, items: list[Any], k: int) -> bool:
        if k + 1 < len(items):
            nxt = items[k + 1]
            data = nxt.data if nxt.get_type() == "BAD_DATA" else nxt._msgbuf
            return bool(data) and data[0] in _MAGICS
        if self.mav.buf_len() == 0:
            return True
        return self.mav.buf[self.mav.buf_index] in _MAGICS

    def _open_region(self, start: int, length: int, reason: str) -> None:
        kind = "malformed" if "CRC" not in reason else "bad_crc"
        if "unknown id" in reason:
            kind = "unknown_id"
        if self._region is not None and start >= self._region[0]:
            self._drop(self._region[1], self.drop_reasons.get(self._region[1], ""))
            self._region = None
        if self._region is None:
            self._region = (start + length, kind)
            self.drop_reasons[kind] = reason
        else:
            self._region = (max(self._region[0], start + length), self._region[1])

    def _close_region(self, start: int) -> None:
        if self._region is None:
            return
        end, kind = self._region
        self._region = None
        if start < end:
            # A good frame began inside the bad one: the bad one was cut short.
            self._drop("malformed", "truncated frame (a valid frame starts inside it)")
        else:
            self._drop(kind, self.drop_reasons.get(kind, kind))

    def _rescan(self, bad: Any, later: list[Any]) -> list[Any] | None:
        """Put back everything after the first byte of ``bad`` and parse again."""
        raw = bad.data if bad.get_type() == "BAD_DATA" else bad._msgbuf
        rest = bytearray(raw[1:])
        for m in later:
            rest += m.data if m.get_type() == "BAD_DATA" else m._msgbuf
        rest += self.mav.buf[self.mav.buf_index :]
        self.mav.buf = rest
        self.mav.buf_index = 0
        self.mav.expected_length = _PARSER_IDLE_LENGTH
        self._pos += 1
        return self.mav.parse_buffer(b"")
