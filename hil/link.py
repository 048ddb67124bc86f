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
``unsigned`` and ``bad_signature``.

The parser is linear in its input whatever it is fed: it walks a receive buffer once, from
one start byte (0xFD, 0xFE) to the next; after a bad frame it goes on from the byte after that
frame's start (so a truncated frame does not swallow the good frame behind it) and never
parses again what it rejected. Each byte is looked at by the start-byte search once and by the
framing checks of at most one maximal frame's worth (280 bytes) of candidate starts before it.
A poll parses for at most ``_PARSE_BUDGET_S`` and holds at most ``_RX_BACKLOG_MAX`` bytes
unparsed (the rest waits in the kernel), so a flood delays the caller's loop by milliseconds,
never stalls it.

Partners. A ``udpout`` link sends to its configured address only. A ``udpin`` link sends to
one partner, as PX4's receiver does: the sender of its first accepted frame, replaced only by a
validly signed frame (on a signed link) or after the partner has been silent for
``partner_timeout_s``. A ``tcpin`` server keeps its client while that client answers: a new
client is refused (closed at once, counted as ``clients_refused``, logged once per client)
unless ``allow_takeover``, or the client has been silent for ``client_timeout_s``.

Writes never block: stream and serial frames wait in a bounded queue (``_TX_BUFFER_MAX``);
a far end that stops reading for ``timeout_s`` is a lost link (logged, :attr:`Link.tx_stalled`,
:meth:`Link.is_alive` false) and the queue is dropped (counted in ``tx_dropped``).

MAVLink 2 signing (``signing_key``, 32 bytes): every frame sent is signed, and only frames with
a valid signature and a fresh timestamp are used. The signature is checked before the replay
timestamp of its stream is advanced (pymavlink advances it first, so a forged frame with a
future timestamp would lock the real ground station out). The replay timestamps of every
stream (link id, system, component) and the link's own timestamp are kept in a file beside the
key (``signing_state``; by default ``<key file>.<link>.signing-state.json``), written
atomically every ``_SIGNING_SAVE_S`` when they changed and at close, so a frame captured
before a restart is refused after it. :func:`read_signing_key` reads a key file; the key is
never logged.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import math
import os
import re
import select
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from fastcrc.crc16 import mcrf4xx  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from hil.codec import Codec, codec_for, decode_frames  # noqa: E402
from hil.wire import mavlink2, validate  # noqa: E402

__all__ = ["Link", "LinkError", "SigningKey", "listen_url", "read_signing_key"]

log = logging.getLogger(__name__)

_MAGICS = (mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2)
_MAGIC_RE = re.compile(b"[\xfd\xfe]")
_MAVLINK_MAP = mavlink2.mavlink_map
_CRC_EXTRA = {i: bytes([c.crc_extra]) for i, c in _MAVLINK_MAP.items()}
_READ_SIZE = 65536
_RX_BACKLOG_MAX = 2 * _READ_SIZE  # bytes read but not parsed before reading stops
_PARSE_BUDGET_S = 0.002  # parsing per poll (s): a flood delays the caller by this, no more
_TX_BUFFER_MAX = 256 * 1024  # bytes queued on a stream or serial port before frames are dropped
_UDP_DATAGRAM_MAX = 1400  # bytes of frames in one corked UDP datagram (below Ethernet's MTU)
_PARTNER_TIMEOUT_S = 5.0  # udpin: silence after which another sender may become the partner
_CONNECT_TIMEOUT_S = 2.0
_ACCEPT_INTERVAL_S = 0.01  # tcpin with a client, busy-polling: how often to look at the queue
_LISTEN_BACKLOG = 16
_SIGNING_SAVE_S = 0.5  # signing state written at most this often (s), and at close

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
    "tx_stalls",
    "connects",
    "disconnects",
    "connect_failures",
    "clients_refused",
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


class SigningKey(bytes):
    """A signing key read from a file: the key's bytes, and ``path``, where the :class:`Link`
    using it keeps its replay state (beside the key). Its repr names a fingerprint, never
    the key."""

    path: str | None = None

    def __repr__(self) -> str:
        return f"SigningKey({key_fingerprint(bytes(self))}, path={self.path!r})"


def read_signing_key(path: str | os.PathLike) -> SigningKey:
    """A MAVLink 2 signing key from a file: 32 raw bytes, or 64 hex digits (one line).

    The result is a :class:`SigningKey` (bytes) that remembers ``path``, so that a link
    using it keeps its replay timestamps beside the key file.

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
    out = SigningKey(key)
    out.path = os.fspath(path)
    return out


def key_fingerprint(key: bytes) -> str:
    """A short, non-reversible name of a key for log lines (first 8 hex of its SHA-256)."""
    return hashlib.sha256(b"saucer-hil key id" + key).hexdigest()[:8]


def _state_path(key_path: str, url: str) -> Path:
    """Where a link on ``url`` keeps the replay state of the key at ``key_path``."""
    return Path(f"{key_path}.{re.sub(r'[^A-Za-z0-9.]+', '_', url)}.signing-state.json")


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
    signing_state : str or Path, optional
        File of the replay timestamps (JSON, written atomically). Default: beside the key
        file when ``signing_key`` is a :class:`SigningKey` read from one, else none (the
        state then lives only as long as the link).
    allow_takeover : bool
        ``tcpin``: a new client replaces one that is connected and answering (default: it is
        refused while the current one answers).
    client_timeout_s : float, optional
        ``tcpin``: silence (s) after which the client's place is free (default ``timeout_s``).
    partner_timeout_s : float
        ``udpin``: silence (s) of the partner after which another sender may take its place.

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
        signing_state: str | os.PathLike | None = None,
        allow_takeover: bool = False,
        client_timeout_s: float | None = None,
        partner_timeout_s: float = _PARTNER_TIMEOUT_S,
    ) -> None:
        self.url = _normalize_url(url)
        self.name = name or self.url
        self.baud = baud
        self.accept_sysid = accept_sysid
        self.validator = validator
        self.on_invalid = on_invalid
        self.timeout_s = timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.allow_takeover = allow_takeover
        self.client_timeout_s = timeout_s if client_timeout_s is None else client_timeout_s
        self.partner_timeout_s = partner_timeout_s
        self.mav = mavlink2.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.signing = signing_key is not None
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._signing_state: Path | None = None
        self._signing_dirty = False
        self._signing_saved_at = -math.inf
        self._signing_save_failed = False
        if signing_key is not None:
            if signing_state is None and getattr(signing_key, "path", None):
                signing_state = _state_path(signing_key.path, self.url)
            self._signing_state = Path(signing_state) if signing_state is not None else None
            self._setup_signing(bytes(signing_key))
        self.drop_reasons: dict[str, str] = {}  # last reason seen per drop kind
        self._conn: Any = None
        self._kind = ""
        self._client: socket.socket | None = None  # tcpin: the accepted client
        self._udp_dest: tuple[str, int] | None = None  # udpout: where frames go
        self._partner: tuple[str, int] | None = None  # udpin: where frames go
        self._partner_rx = -math.inf  # udpin: when the partner last sent an accepted frame
        self._rx_addr: tuple[str, int] | None = None  # udp: sender of the bytes being parsed
        self._rx = bytearray()  # bytes read, not parsed yet (an incomplete frame, a backlog)
        self._rx_base = 0  # stream offset of _rx[0]
        self._rx_pending = False  # the parse stopped at its time budget with bytes to go
        self.parse_work = {"candidates": 0, "bytes_examined": 0}  # for the linearity test
        self._tx = bytearray()
        self._udp_batch = bytearray()  # corked UDP frames, sent as one datagram at flush
        self._udp_frames = 0
        self._corked = False  # stream links: hold frames until flush() (one write per batch)
        self._last_rx = -math.inf
        self._next_connect = 0.0
        self._next_accept = 0.0
        self._accept_ready = False  # select saw the listening socket readable
        self._client_since = -math.inf  # tcpin: when the current client connected
        self._refusal_logged = False  # tcpin: a refusal was logged for the current client
        self._tx_blocked_since: float | None = None  # queued bytes that could not be written
        self.tx_stalled = False  # the far end stopped reading (a lost link)
        self._alive_logged = False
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
        if self._signing_state is not None:
            self._load_signing_state(self._signing_state)

    def _load_signing_state(self, path: Path) -> None:
        """Take the replay timestamps a previous run kept (a missing file: a first run)."""
        sig = self.mav.signing
        try:
            doc = json.loads(path.read_text())
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in doc["streams"]}
            timestamp = int(doc["timestamp"])
        except FileNotFoundError:
            return
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("%s: signing state %s unreadable (%s): starting without it, so frames "
                      "captured before this start may be taken once", self.name, path, exc)
            return
        sig.stream_timestamps.update(streams)
        sig.timestamp = max(sig.timestamp, timestamp + 1)
        log.info("%s: signing state of %d stream(s) from %s", self.name, len(streams), path)

    def save_signing_state(self) -> None:
        """Write the replay timestamps to the state file (atomically: a temporary file in the
        same folder, then a rename), if the link keeps one. Never raises: an unwritable file
        is logged."""
        path = self._signing_state
        if path is None:
            return
        sig = self.mav.signing
        doc = {"format": "saucer-hil-signing-state/1", "timestamp": sig.timestamp,
               "streams": [[*k, t] for k, t in sorted(sig.stream_timestamps.items())]}
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                json.dump(doc, fh)
            os.replace(tmp, path)
        except OSError as exc:
            # logged once; tried again every _SIGNING_SAVE_S (a folder made writable later)
            (log.debug if self._signing_save_failed else log.error)(
                "%s: cannot write the signing state %s: %s (frames taken meanwhile could be "
                "replayed after a restart)", self.name, path, exc)
            self._signing_save_failed = True
            self._signing_saved_at = time.monotonic()
            return
        if self._signing_save_failed:
            log.warning("%s: signing state %s written again", self.name, path)
            self._signing_save_failed = False
        self._signing_dirty = False
        self._signing_saved_at = time.monotonic()

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """The signature alone (pymavlink's ``decode`` calls this; it changes no state).

        The replay timestamp is taken in :meth:`_fresh_timestamp`, when the frame is admitted
        in stream order, after its system id is checked.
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
        self._signing_dirty = True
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
            conn.listen.listen(_LISTEN_BACKLOG)  # mavutil's backlog of 1 delays connects
        else:
            self._kind = "serial"
            fd = conn.port.fd
            if fd is not None:  # writes never block: a far end that stops reading is a lost link
                fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)
        if self._kind in ("tcp", "serial", "udpout", "udpin"):
            self._on_connect()
        log.info("%s: opened (%s)", self.name, self._kind)

    def _on_connect(self) -> None:
        self._counts["connects"] += 1
        self._reset_parser()
        self._tx.clear()
        self._tx_blocked_since = None
        self.tx_stalled = False

    def _on_disconnect(self, why: str) -> None:
        self._counts["disconnects"] += 1
        self._flush_parser_at_eof()
        self._tx.clear()
        self._tx_blocked_since = None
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
        """Close the transport (idempotent); the signing state is written first."""
        if self._signing_dirty:
            self.save_signing_state()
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
        """True if connected, a valid message arrived within ``timeout_s`` and the far end
        reads what is sent (not :attr:`tx_stalled`)."""
        return self.connected and self.silence_s() <= self.timeout_s and not self.tx_stalled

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
        # stream and serial: a bounded queue, written without blocking
        if len(self._tx) > _TX_BUFFER_MAX:
            self._counts["tx_dropped"] += 1
            return
        self._tx += buf
        self._counts["tx_frames"] += 1
        self._counts["tx_bytes"] += len(buf)
        if not self._corked:
            self._flush_tx()

    def _send_datagram(self, data: bytes | bytearray, frames: int) -> None:
        """One UDP datagram of ``frames`` whole frames to the peer(s); counted either way."""
        try:
            dest = self._udp_dest if self._kind == "udpout" else self._partner
            if dest is None:  # udpin before anyone spoke
                self._counts["tx_dropped"] += frames
                return
            self._conn.port.sendto(data, dest)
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

    def _stream_socket(self) -> Any:
        if self._kind == "tcpin":
            return self._client
        if self._kind == "tcp" and self._conn is not None:
            return self._conn.port
        return None

    def cork(self) -> None:
        """Hold the frames sent until :meth:`flush`, so that a batch of messages (one sensor
        period, one turn of telemetry) leaves in one write: one stream write on TCP, datagrams
        of up to ``_UDP_DATAGRAM_MAX`` bytes of whole frames on UDP, one write on a serial
        port."""
        self._corked = True

    def flush(self) -> None:
        """Send what :meth:`cork` held, and stop holding."""
        self._corked = False
        if self._udp_frames:
            self._flush_datagram()
        self._flush_tx()

    def _flush_tx(self) -> None:
        """Write what the queue holds without blocking; note when the far end stops reading."""
        if self._kind == "serial":
            fd = self._conn.port.fd if self._conn is not None else None
            send = None if fd is None else (lambda b: os.write(fd, b))
        else:
            sock = self._stream_socket()
            send = None if sock is None else sock.send
        while self._tx and send is not None:
            try:
                sent = send(self._tx)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # the peer reset or closed: a lost link, never a crash
                self._counts["tx_dropped"] += 1
                self._on_disconnect(f"write: {exc}")
                return
            if sent <= 0:
                break
            del self._tx[:sent]
            if self.tx_stalled:
                self.tx_stalled = False
                log.warning("%s: the far end reads again", self.name)
        if not self._tx:
            self._tx_blocked_since = None
        elif self._tx_blocked_since is None:
            self._tx_blocked_since = time.monotonic()

    def _check_stall(self, now: float) -> None:
        """A queue that could not be written for ``timeout_s``: the far end stopped reading."""
        since = self._tx_blocked_since
        if since is None or now - since <= self.timeout_s:
            return
        if not self.tx_stalled:
            self.tx_stalled = True
            self._counts["tx_stalls"] += 1
            log.warning("%s: link lost: the far end stopped reading (%d bytes unwritten for "
                        "%.1f s); dropping what is queued", self.name, len(self._tx), now - since)
        self._counts["tx_dropped"] += 1
        self._tx.clear()
        self._tx_blocked_since = now  # writes are tried again; the next stall is not logged

    # ------------------------------------------------------------------ receiving

    def poll(self, timeout: float = 0.0, spin_s: float = 0.0) -> list[Any]:
        """Validated messages that arrived, waiting at most ``timeout`` s for the first one.

        ``spin_s``: busy-poll that long before blocking in ``select`` (a lockstep peer's
        answer is due within a few hundred microseconds; waking from ``select`` adds tens).

        Never raises on network input: bad frames are counted and dropped. Handles
        reconnection (``tcp:``, serial) and new clients (``tcpin:``) on the way. Returns at
        most ``_PARSE_BUDGET_S`` after ``timeout`` however much arrives.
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
            if now < spin_end or self._rx_pending:
                continue
            fds = self._wait_fds()
            if not fds:
                time.sleep(min(remaining, 0.05))
                continue
            try:
                ready, _, _ = select.select(fds, [], [], remaining)
            except (OSError, ValueError):
                time.sleep(min(remaining, 0.01))
                continue
            if self._kind == "tcpin" and self._conn is not None and self._conn.listen in ready:
                self._accept_ready = True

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
        if self._signing_dirty and now - self._signing_saved_at >= _SIGNING_SAVE_S:
            self.save_signing_state()
        if self._conn is None:
            if now >= self._next_connect:
                self._open()
            return
        if self._kind == "tcpin" and (
            self._client is None or self._accept_ready or now >= self._next_accept
        ):
            # with a client: when select saw a connection, or (busy-polling) every 10 ms
            self._next_accept = now + _ACCEPT_INTERVAL_S
            self._accept_ready = False
            self._accept()
        if self._tx:
            self._flush_tx()
            self._check_stall(now)
        alive = self.is_alive()
        if alive != self._alive_logged:
            self._alive_logged = alive
            if alive:
                log.info("%s: link up", self.name)
            elif self.connected and not self.tx_stalled:  # a stall is logged where it is seen
                log.warning("%s: link lost (silent %.1f s)", self.name, self.silence_s())

    def _client_answering(self, now: float) -> bool:
        """The current tcpin client is connected (no EOF waiting) and spoke recently."""
        if now - max(self._last_rx, self._client_since) > self.client_timeout_s:
            return False
        try:
            if self._client.recv(1, socket.MSG_PEEK) == b"":
                self._on_disconnect("EOF")
                return False
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self._on_disconnect(f"read: {exc}")
            return False
        return True

    def _accept(self) -> None:
        while True:
            try:
                client, addr = self._conn.listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.error("%s: accept failed: %s", self.name, exc)
                return
            now = time.monotonic()
            if self._client is not None and not self.allow_takeover and (
                self._client_answering(now)
            ):
                self._counts["clients_refused"] += 1
                if not self._refusal_logged:
                    self._refusal_logged = True
                    log.warning("%s: refused client %s: %s is connected and answering (a "
                                "takeover needs --allow-takeover; further refusals counted)",
                                self.name, addr, self.peer)
                client.close()
                continue
            if self._client is not None:
                log.warning("%s: new client %s replaces %s (%s)", self.name, addr, self.peer,
                            "takeover allowed" if self.allow_takeover else
                            f"silent {now - max(self._last_rx, self._client_since):.1f} s")
                self._on_disconnect("replaced by a new client")
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client
            self._client_since = now
            self._refusal_logged = False
            self.peer = addr
            self._on_connect()
            log.info("%s: client %s connected", self.name, addr)

    def _read_available(self, out: list[Any]) -> None:
        """Read and parse what arrived: at most ``_PARSE_BUDGET_S`` of parsing, reading only
        while less than ``_RX_BACKLOG_MAX`` bytes wait to be parsed."""
        if not self.connected:
            return
        deadline = time.monotonic() + _PARSE_BUDGET_S
        if self._rx_pending:
            self._parse(out, deadline)
        for _ in range(64):  # bounded, so a flood cannot starve the caller
            if (self._rx_pending or len(self._rx) >= _RX_BACKLOG_MAX or not self.connected
                    or time.monotonic() > deadline):
                return  # the rest waits in the kernel's buffer (a stream's sender is held)
            try:
                if self._kind in ("tcp", "tcpin"):
                    sock = self._stream_socket()
                    data = sock.recv(_READ_SIZE)
                    if not data:
                        self._on_disconnect("EOF")
                        return
                elif self._kind in ("udpin", "udpout"):
                    data, self._rx_addr = self._conn.port.recvfrom(_READ_SIZE)
                else:
                    waiting = self._conn.port.in_waiting
                    if not waiting:
                        return
                    data = self._conn.port.read(min(waiting, _READ_SIZE))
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
            self._feed(data, out, deadline)
            if len(data) < _READ_SIZE and self._kind in ("tcp", "tcpin"):
                return  # the stream's buffer is drained (a second recv would only raise)

    def _note_sender(self) -> None:
        """An accepted frame came from ``_rx_addr`` (UDP): latch or keep the partner."""
        addr = self._rx_addr
        if addr is None:
            return
        if self._kind != "udpin":
            self.peer = addr  # who answers a udpout link; frames still go to its address
            return
        now = time.monotonic()
        if addr == self._partner:
            self._partner_rx = now
            return
        silent = now - self._partner_rx
        if self._partner is None or self.signing or silent > self.partner_timeout_s:
            # the first partner; on a signed link, a validly signed frame; or the partner is
            # silent: the new sender gets the telemetry (PX4's receiver latches its partner)
            if self._partner is not None:
                log.warning("%s: partner %s -> %s (%s)", self.name, self._partner, addr,
                            "signed frame" if self.signing else f"silent {silent:.1f} s")
            self._partner = addr
            self._partner_rx = now
            self.peer = addr

    # ------------------------------------------------------------------ parsing

    def _reset_parser(self) -> None:
        self._rx.clear()
        self._rx_base = 0
        self._rx_pending = False
        self._region = None

    def _flush_parser_at_eof(self) -> None:
        if self._region is not None:
            self._drop(self._region[1], "region open at end of stream")
        elif self._rx and self._rx[0] in _MAGICS:
            self._drop("malformed", f"truncated frame at end of stream ({len(self._rx)} bytes)")
        self._reset_parser()

    def _drop(self, kind: str, reason: str) -> None:
        self._counts["drop_" + kind] += 1
        self.drop_reasons[kind] = reason
        log.debug("%s: dropped (%s) %s", self.name, kind, reason)

    def _feed(self, data: bytes, out: list[Any], deadline: float | None = None) -> None:
        """Parse ``data`` (appended to what waits), until ``deadline`` (monotonic s) if
        given, else to the end."""
        if self.fast_decode and not self.signing and self._region is None and not self._rx:
            # Fast path: whole, valid, unsigned MAVLink 2 frames of known messages, decoded by
            # hil.codec; from the first byte it does not take, the parser below.
            msgs, taken = decode_frames(data)
            for m in msgs:
                self._rx_base += len(m._msgbuf)
                self._admit(m, m.get_type(), out)
            self.parse_work["bytes_examined"] += taken
            if taken == len(data):
                return
            data = data[taken:]
        self._rx += data
        self._parse(out, deadline)

    def _parse(self, out: list[Any], deadline: float | None) -> None:
        """Frames from the receive buffer, each byte examined a bounded number of times.

        From a start byte, the header gives the frame's length; a frame that is not all there
        yet waits for more bytes. A frame whose flags, CRC or decoding fail opens a bad region
        (see :meth:`_open_region`) and the search goes on from the byte after its start byte;
        bytes that are no start byte are skipped by one C-level search.
        """
        buf = self._rx
        n = len(buf)
        base = self._rx_base
        i = 0
        work = 0
        candidates = 0
        fast = self.fast_decode
        self._rx_pending = False
        while i < n:
            c = buf[i]
            if c != 0xFD and c != 0xFE:
                found = _MAGIC_RE.search(buf, i)
                j = found.start() if found is not None else n
                self._counts["garbage_bytes"] += j - i
                work += j - i
                i = j
                continue
            candidates += 1
            if deadline is not None and not candidates & 31 and time.monotonic() > deadline:
                self._rx_pending = True
                break
            if c == 0xFD:
                if n - i < 10:
                    break  # wait for the header
                flags = buf[i + 2]
                sig_len = 13 if flags & 1 else 0
                flen = buf[i + 1] + 12 + sig_len
                work += 10
                if flags & 0xFE:
                    region = self._region
                    if region is not None and base + i < region[0]:  # inside a bad region
                        if base + i + flen > region[0]:
                            self._region = (base + i + flen, region[1])
                    else:
                        self._open_region(base + i, flen, f"invalid incompat_flags 0x{flags:x}")
                    i += 1
                    continue
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            else:
                if n - i < 6:
                    break
                flags = sig_len = 0
                flen = buf[i + 1] + 8
                msgid = buf[i + 5]
                work += 6
            end = i + flen
            if end > n:
                break  # wait for the rest of the frame
            start = base + i
            if msgid not in _MAVLINK_MAP:
                if end < n and buf[end] != 0xFD and buf[end] != 0xFE:
                    self._open_region(start, flen, "unknown id with no frame behind it")
                    i += 1
                    continue
                self._close_region(start)
                self._drop("unknown_id", f"UNKNOWN_{msgid}")
                i = end
                continue
            work += flen
            crc_at = end - sig_len - 2
            crc = mcrf4xx(_CRC_EXTRA[msgid], mcrf4xx(bytes(buf[i + 1 : crc_at])))
            if crc != buf[crc_at] | (buf[crc_at + 1] << 8):
                self._open_region(start, flen, f"invalid MAVLink CRC in msgID {msgid}")
                i += 1
                continue
            frame = buf[i:end]
            codec = codec_for(msgid) if fast and not flags and c == 0xFD else None
            try:
                if codec is not None:
                    m = codec.decode(frame, frame[4], frame[5], frame[6])
                else:
                    m = self.mav.decode(frame)
            except Exception as exc:  # noqa: BLE001 - MAVError, or a field pymavlink chokes on
                self._open_region(start, flen, str(getattr(exc, "message", exc)))
                i += 1
                continue
            self._close_region(start)
            i = end
            self._admit(m, m.get_type(), out)
        if i:
            del buf[:i]
            self._rx_base = base + i
        self.parse_work["candidates"] += candidates
        self.parse_work["bytes_examined"] += work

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
        if self._rx_addr is not None:
            self._note_sender()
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

    def _open_region(self, start: int, length: int, reason: str) -> None:
        """A bad frame at stream offset ``start``: counted once, when the region it claims
        (``length`` bytes) ends, together with the bad frames that start inside it; as a
        truncated frame if a good frame starts inside it."""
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
