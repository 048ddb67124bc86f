"""Link layer: counters of bad frames, partial frames, TCP reconnection, UDP peers, serial."""

from __future__ import annotations

import math
import os
import socket
import time

import pytest

from hil.link import Link
from hil.wire import mavlink2

pytestmark = pytest.mark.timeout(30)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def encoder(sysid: int = 1, compid: int = 1) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def heartbeat() -> mavlink2.MAVLink_heartbeat_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


def sensor(xacc: float = 0.0) -> mavlink2.MAVLink_hil_sensor_message:
    return mavlink2.MAVLink_hil_sensor_message(
        1000, xacc, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 15.0, 0x1BFF
    )


def collect(link: Link, n: int, timeout: float = 3.0) -> list:
    got: list = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        got += link.poll(0.05)
    return got


@pytest.fixture
def udp_pair():
    """A udpin Link and a raw UDP socket sending to it."""
    port = free_port(socket.SOCK_DGRAM)
    link = Link(f"udpin:127.0.0.1:{port}", name="rx")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    yield link, lambda b: tx.sendto(bytes(b), ("127.0.0.1", port))
    tx.close()
    link.close()


def test_counters_reject_bad_crc_truncated_nan_unknown_and_sysid(udp_pair):
    link, send = udp_pair
    link.accept_sysid = lambda s: s != 99
    enc = encoder()
    good = heartbeat().pack(enc)

    bad_crc = bytearray(heartbeat().pack(enc))
    bad_crc[-1] ^= 0xFF
    send(bad_crc + good)  # corrupted CRC, then a good frame in the same datagram

    half = sensor().pack(enc)[:15]
    send(bytes(half) + good)  # truncated frame, with a good frame right behind it

    send(sensor(xacc=math.nan).pack(enc))  # NaN field
    send(sensor(xacc=1e6).pack(enc))  # out of range

    unknown = bytearray(heartbeat().pack(enc))
    unknown[7:10] = (0x42, 0x42, 0x00)  # msgid 0x4242, not in the dialect
    send(unknown + good)

    send(heartbeat().pack(encoder(sysid=99)))  # wrong system id
    send(b"\x00\x11garbage" + good)

    got = collect(link, 4)
    time.sleep(0.1)
    got += link.poll(0.1)
    c = link.counters()
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 4
    assert c["rx_frames"] == 4
    assert c["drop_bad_crc"] == 1
    assert c["drop_malformed"] == 1
    assert c["drop_invalid"] == 2
    assert c["drop_unknown_id"] == 1
    assert c["drop_wrong_sysid"] == 1
    assert c["garbage_bytes"] >= 9
    assert "not finite" in link.drop_reasons["invalid"] or "beyond" in link.drop_reasons["invalid"]
    link.log_counters()


def test_partial_frames_byte_by_byte(udp_pair):
    link, send = udp_pair
    enc = encoder()
    stream = b"".join(heartbeat().pack(enc) for _ in range(3)) + sensor().pack(enc)
    for i in range(0, len(stream), 5):
        send(stream[i : i + 5])
    got = collect(link, 4)
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3 + ["HIL_SENSOR"]
    assert link.counters()["drop_bad_crc"] == 0


def test_poll_is_non_blocking_and_times_out(udp_pair):
    link, _ = udp_pair
    t0 = time.monotonic()
    assert link.poll(0.0) == []
    assert time.monotonic() - t0 < 0.05
    t0 = time.monotonic()
    assert link.poll(0.2) == []
    assert 0.15 < time.monotonic() - t0 < 0.5
    assert not link.is_alive()


def test_udpin_answers_peer_and_udpout_learns_reply_address():
    port = free_port(socket.SOCK_DGRAM)
    server = Link(f"udpin:127.0.0.1:{port}", name="server", source_system=1)
    client = Link(f"udpout:127.0.0.1:{port}", name="client", source_system=255)
    try:
        client.send(heartbeat())
        assert [m.get_type() for m in collect(server, 1)] == ["HEARTBEAT"]
        assert server.peer[0] == "127.0.0.1"
        server.send(heartbeat())  # goes to whoever spoke
        got = collect(client, 1)
        assert got and got[0].get_srcSystem() == 1
        assert client.is_alive()
        # the client socket is bound to loopback only
        assert client._conn.port.getsockname()[0] == "127.0.0.1"
    finally:
        client.close()
        server.close()


def test_tcp_server_serves_a_reconnecting_client():
    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="server")
    try:
        for round_ in range(3):
            client = Link(f"tcp:127.0.0.1:{port}", name=f"client{round_}", source_system=2)
            assert client.connected
            client.send(heartbeat())
            got = collect(server, 1)
            assert [m.get_srcSystem() for m in got] == [2]
            server.send(heartbeat())
            assert collect(client, 1)
            client.close()
            end = time.monotonic() + 2
            while server.connected and time.monotonic() < end:
                server.poll(0.05)
            assert not server.connected  # EOF noticed, waiting for the next client
        c = server.counters()
        assert c["connects"] == 3 and c["disconnects"] == 3
    finally:
        server.close()


def test_tcp_client_detects_eof_and_reconnects(capfd):
    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="server")
    client = Link(f"tcp:127.0.0.1:{port}", name="client", reconnect_interval_s=0.1)
    try:
        client.send(heartbeat())
        assert collect(server, 1)
        server.close()  # the server goes away: the client must see EOF
        end = time.monotonic() + 2
        while client.connected and time.monotonic() < end:
            client.poll(0.05)
        assert not client.connected
        assert client.counters()["disconnects"] == 1
        for _ in range(5):
            client.poll(0.05)  # retries, refused: no exception, no print storm
        server = Link(f"tcpin:127.0.0.1:{port}", name="server2")
        end = time.monotonic() + 3
        while not client.connected and time.monotonic() < end:
            client.poll(0.05)
        assert client.connected
        client.send(heartbeat())
        assert collect(server, 1)
        assert "EOF on TCP socket" not in capfd.readouterr().out
    finally:
        client.close()
        server.close()


def test_tcp_client_started_before_server_connects_later():
    port = free_port()
    client = Link(f"tcp:127.0.0.1:{port}", name="early", reconnect_interval_s=0.1)
    assert not client.connected
    server = Link(f"tcpin::{port}", name="server")  # empty host binds 127.0.0.1
    try:
        assert server._conn.listen.getsockname()[0] == "127.0.0.1"
        end = time.monotonic() + 3
        while not client.connected and time.monotonic() < end:
            client.poll(0.05)
        assert client.connected
    finally:
        client.close()
        server.close()


def test_lost_link_by_silence(udp_pair):
    link, send = udp_pair
    link.timeout_s = 0.2
    send(heartbeat().pack(encoder()))
    assert collect(link, 1)
    assert link.is_alive()
    time.sleep(0.3)
    link.poll(0.0)
    assert not link.is_alive()
    assert link.silence_s() >= 0.3


def test_serial_device_on_a_pty():
    master, slave = os.openpty()
    try:
        link = Link(os.ttyname(slave), baud=921600, name="serial")
        assert link.kind == "serial"
        os.write(master, heartbeat().pack(encoder(sysid=3)))
        got = collect(link, 1)
        assert [m.get_srcSystem() for m in got] == [3]
        link.send(heartbeat())
        data = os.read(master, 100)
        assert data[0] == 0xFD
        link.close()
    finally:
        os.close(master)
        os.close(slave)


def test_udpout_keeps_its_configured_peer_whoever_answers():
    """A udpout link sends to the address it was given, not to whoever sends to it (a
    stranger's datagram must not move the telemetry); frames from elsewhere are still read."""
    port = free_port(socket.SOCK_DGRAM)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the configured peer
    listener.bind(("127.0.0.1", port))
    listener.settimeout(2.0)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a stranger
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.3)
    link = Link(f"udpout:127.0.0.1:{port}", name="fc")
    try:
        link.send(heartbeat())
        _, fc_addr = listener.recvfrom(1000)
        other.sendto(heartbeat().pack(encoder(sysid=255)), fc_addr)
        assert collect(link, 1)
        link.send(heartbeat())
        data, _ = listener.recvfrom(1000)
        assert data[0] == 0xFD
        with pytest.raises(TimeoutError):
            other.recvfrom(1000)
    finally:
        link.close()
        listener.close()
        other.close()


def test_random_bytes_and_mutated_frames_never_raise():
    import random

    rng = random.Random(1234)
    link = Link(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", name="fuzz")
    enc = encoder()
    frames = [heartbeat().pack(enc), sensor().pack(enc), sensor(xacc=math.nan).pack(enc)]
    out: list = []
    try:
        for _ in range(3000):
            buf = bytearray(rng.choice(frames))
            for _ in range(rng.randint(0, 3)):
                buf[rng.randrange(len(buf))] = rng.randrange(256)
            if rng.random() < 0.2:
                buf = buf[: rng.randrange(len(buf))]
            if rng.random() < 0.1:
                buf = bytearray(rng.randbytes(rng.randint(1, 300)))
            link._feed(bytes(buf), out)
        link._feed(b"".join(frames[:2]) * 3, out)  # the stream recovers
        c = link.counters()
        assert all(m.get_type() in ("HEARTBEAT", "HIL_SENSOR") for m in out)
        assert out[-1].get_type() == "HIL_SENSOR"
        assert c["rx_frames"] == len(out)
        assert c["drop_bad_crc"] + c["drop_malformed"] + c["drop_unknown_id"] > 100
    finally:
        link.close()


def test_corked_udp_frames_leave_as_few_datagrams_that_pymavlink_reads_whole():
    """cork()/flush() on UDP: whole frames packed into datagrams of at most 1400 bytes (as PX4
    batches its UDP output); a pymavlink reader gets every frame, in order."""
    port = free_port(socket.SOCK_DGRAM)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(1.0)
    link = Link(f"udpout:127.0.0.1:{port}", name="tx")
    try:
        link.cork()
        for i in range(100):
            link.send(mavlink2.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        held = 100 - link.counters()["tx_frames"]
        assert 0 < held < 100  # full datagrams left, the last one waits for flush()
        link.flush()
        datagrams = []
        while True:
            try:
                datagrams.append(rx.recv(65536))
            except TimeoutError:
                break
        assert 1 < len(datagrams) <= 4 and max(map(len, datagrams)) <= 1400
        reader = encoder()
        got = [m for d in datagrams for m in reader.parse_buffer(d) or []]
        assert [m.time_boot_ms for m in got] == list(range(100))
        assert link.counters()["tx_frames"] == 100
        link.send(heartbeat())  # uncorked again: sent at once
        assert link.counters()["tx_frames"] == 101
    finally:
        link.close()
        rx.close()


def test_a_peer_that_resets_while_frames_are_corked_is_a_lost_link_not_a_crash():
    """hil-plant corks a sensor period and flushes it; a flight controller killed in between
    resets the connection (seen as ECONNRESET or EPIPE at the flush)."""
    import struct

    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="plant")
    client = socket.create_connection(("127.0.0.1", port))
    try:
        end = time.monotonic() + 3
        while not server.connected and time.monotonic() < end:
            server.poll(0.05)
        assert server.connected
        client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        client.close()  # RST
        time.sleep(0.05)
        for _ in range(3):  # the first write may still be accepted by the kernel
            server.cork()
            for _ in range(50):
                server.send(sensor())
            server.flush()  # must not raise
            time.sleep(0.02)
        assert not server.connected
        assert server.counters()["disconnects"] == 1
        server.poll(0.0)  # and it carries on
    finally:
        server.close()


# --- the parser is linear in its input ----------------------------------------------------------


def _hostile_inputs(n: int) -> dict[str, bytes]:
    import random

    rng = random.Random(n)
    enc = encoder()
    frames = []
    while sum(map(len, frames)) < n:
        f = bytearray(sensor().pack(enc) if rng.random() < 0.5 else heartbeat().pack(enc))
        if rng.random() < 0.1:
            f[rng.randrange(len(f))] ^= 0x5A
        frames.append(bytes(f))
    header = bytes((0xFD, 0xFF, 0, 0, 0, 1, 1, 0, 0, 0))  # a known id claiming 267 bytes
    return {
        "0xfd": b"\xfd" * n,
        "random": rng.randbytes(n),
        "corrupt_frames": b"".join(frames)[:n],
        "long_claims": (header * (n // len(header) + 1))[:n],
        "v1_claims": (b"\xfe\xff" * n)[:n],
    }


def _work(data: bytes) -> dict[str, int]:
    link = Link(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", name="count", validator=None)
    try:
        for i in range(0, len(data), 65536):
            link._feed(data[i : i + 65536], [])
        return dict(link.parse_work)
    finally:
        link.close()


@pytest.mark.parametrize("kind", ["0xfd", "random", "corrupt_frames", "long_claims", "v1_claims"])
def test_the_parser_examines_each_byte_a_bounded_number_of_times(kind):
    """Work counted, not timed: the bytes the parser looks at (start-byte search, headers and
    the frames whose CRC it checks) stay below one maximal frame (280 bytes) per input byte,
    and grow in proportion to the input (the re-scanning parser of issue 12 grew with its
    square: 16 KB of 0xFD took 3.3 s)."""
    small, large = (_work(_hostile_inputs(n)[kind]) for n in (16 * 1024, 64 * 1024))
    for w, n in ((small, 16 * 1024), (large, 64 * 1024)):
        assert w["candidates"] <= n
        assert w["bytes_examined"] <= 280 * n
    ratio = large["bytes_examined"] / max(1, small["bytes_examined"])
    assert 3.0 < ratio < 5.0, (small, large)


def test_a_flood_is_parsed_over_several_polls_and_the_frame_behind_it_still_arrives(udp_pair):
    """A poll parses for a bounded time: 60 KB of 0xFD (tens of milliseconds to parse) are
    left partly for the next poll, and the heartbeat behind them is found."""
    link, send = udp_pair
    send(b"\xfd" * 60_000 + heartbeat().pack(encoder()))
    time.sleep(0.05)
    first = link.poll(0.0)
    assert first == [] and link._rx_pending  # stopped at its budget, bytes to go
    got = collect(link, 1, timeout=10.0)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.counters()["drop_malformed"] >= 1


# --- partners: the simulator port and the ground link are not anybody's ------------------------


def _wait(cond, timeout: float = 3.0, step=None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if step is not None:
            step()
        if cond():
            return True
        time.sleep(0.005)
    return False


def _closed_by_peer(sock: socket.socket, timeout: float = 2.0) -> bool:
    sock.settimeout(timeout)
    try:
        return sock.recv(100) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_tcp_server_refuses_a_second_client_while_the_first_answers():
    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="plant", client_timeout_s=0.3)
    fc = Link(f"tcp:127.0.0.1:{port}", name="fc", source_system=2)
    try:
        def answer():
            fc.send(heartbeat())
            fc.poll(0.0)
            server.poll(0.01)

        assert _wait(lambda: server.connected and server.counters()["rx_frames"] > 0, step=answer)
        strangers = [socket.create_connection(("127.0.0.1", port), timeout=2) for _ in range(3)]
        for s in strangers:  # accepted by the kernel at once (backlog > 1), then closed by us
            s.sendall(b"\xfd" * 1000)
        assert _wait(lambda: server.counters()["clients_refused"] == 3, step=answer)
        assert all(_closed_by_peer(s) for s in strangers)
        assert server.connected and server.counters()["connects"] == 1
        server.send(heartbeat())
        assert collect(fc, 1)  # the flight controller still has the port
        # silent for longer than client_timeout_s: its place is free
        time.sleep(0.4)
        server.poll(0.0)
        late = socket.create_connection(("127.0.0.1", port), timeout=2)
        assert _wait(lambda: server.counters()["connects"] == 2, step=lambda: server.poll(0.01))
        late.sendall(heartbeat().pack(encoder(sysid=7)))
        got = collect(server, 1)
        assert [m.get_srcSystem() for m in got] == [7]
        late.close()
        for s in strangers:
            s.close()
    finally:
        fc.close()
        server.close()


def test_tcp_server_with_allow_takeover_lets_a_new_client_replace_the_first():
    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="plant", allow_takeover=True)
    first = socket.create_connection(("127.0.0.1", port), timeout=2)
    try:
        first.sendall(heartbeat().pack(encoder(sysid=2)))
        assert collect(server, 1)
        second = socket.create_connection(("127.0.0.1", port), timeout=2)
        assert _wait(lambda: server.counters()["connects"] == 2, step=lambda: server.poll(0.01))
        assert _closed_by_peer(first)
        assert server.counters()["clients_refused"] == 0
        second.close()
    finally:
        first.close()
        server.close()


def test_a_client_that_connects_while_the_server_waits_in_poll_is_accepted_at_once():
    """No accept poll interval: select wakes the server for the new connection."""
    port = free_port()
    server = Link(f"tcpin:127.0.0.1:{port}", name="plant")
    try:
        import threading

        held: list[socket.socket] = []
        timer = threading.Timer(0.1, lambda: held.append(
            socket.create_connection(("127.0.0.1", port))))
        timer.start()
        server.poll(1.0)  # returns at its timeout (nothing to read), but accepted on the way
        timer.join()
        assert server.connected and server.counters()["connects"] == 1
        held[0].close()
    finally:
        server.close()


def test_udpin_latches_its_partner_and_a_strangers_frames_do_not_move_the_telemetry():
    port = free_port(socket.SOCK_DGRAM)
    link = Link(f"udpin:127.0.0.1:{port}", name="fc", partner_timeout_s=0.3)
    station, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (station, stranger):
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.3)
        station.sendto(heartbeat().pack(encoder(sysid=255)), ("127.0.0.1", port))
        assert collect(link, 1)
        stranger.sendto(heartbeat().pack(encoder(sysid=254)), ("127.0.0.1", port))
        assert collect(link, 1)  # its frames are read ...
        link.send(heartbeat())
        assert station.recvfrom(1000)[0][0] == 0xFD  # ... but the telemetry stays
        with pytest.raises(TimeoutError):
            stranger.recvfrom(1000)
        assert link.peer == station.getsockname()
        time.sleep(0.4)  # the partner is silent for longer than partner_timeout_s
        stranger.sendto(heartbeat().pack(encoder(sysid=254)), ("127.0.0.1", port))
        assert collect(link, 1)
        link.send(heartbeat())
        assert stranger.recvfrom(1000)[0][0] == 0xFD
    finally:
        station.close()
        stranger.close()
        link.close()


def test_signed_udpin_moves_its_partner_only_for_a_validly_signed_frame(tmp_path):
    key = bytes(range(32))
    port = free_port(socket.SOCK_DGRAM)
    link = Link(f"udpin:127.0.0.1:{port}", name="fc", signing_key=key)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.3)
        station, other = socks
        signer = encoder(sysid=255)
        signer.signing.secret_key = key
        signer.signing.sign_outgoing = True
        signer.signing.timestamp = link.mav.signing.timestamp
        station.sendto(heartbeat().pack(signer), ("127.0.0.1", port))
        assert collect(link, 1)
        other.sendto(heartbeat().pack(encoder(sysid=255)), ("127.0.0.1", port))  # unsigned
        link.poll(0.1)
        link.send(heartbeat())
        assert station.recvfrom(1000)[0][0] == 0xFD
        with pytest.raises(TimeoutError):
            other.recvfrom(1000)
        other.sendto(heartbeat().pack(signer), ("127.0.0.1", port))  # the station moved port
        assert collect(link, 1)
        link.send(heartbeat())
        assert other.recvfrom(1000)[0][0] == 0xFD
    finally:
        for s in socks:
            s.close()
        link.close()


def test_signing_state_survives_a_restart_so_a_captured_frame_is_refused(tmp_path):
    from hil.link import read_signing_key

    key_file = tmp_path / "ground.key"
    key_file.write_bytes(bytes(range(32)))
    key_file.chmod(0o600)
    key = read_signing_key(key_file)
    assert key.hex() not in repr(key)
    port = free_port(socket.SOCK_DGRAM)
    signer = encoder(sysid=255)
    signer.signing.secret_key = bytes(key)
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    arm = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    captured = bytes(arm.pack(signer))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Link(f"udpin:127.0.0.1:{port}", name="fc", signing_key=key) as link:
            tx.sendto(captured, ("127.0.0.1", port))
            assert [m.get_type() for m in collect(link, 1)] == ["COMMAND_LONG"]
        state = list(tmp_path.glob("ground.key.*.signing-state.json"))
        assert len(state) == 1 and state[0].stat().st_mode & 0o077 == 0
        with Link(f"udpin:127.0.0.1:{port}", name="fc", signing_key=read_signing_key(key_file)
                  ) as link:  # fmt: skip
            tx.sendto(captured, ("127.0.0.1", port))  # the replay
            signer.signing.timestamp += 1
            tx.sendto(bytes(heartbeat().pack(signer)), ("127.0.0.1", port))  # a fresh frame
            got = collect(link, 1)
            time.sleep(0.05)
            got += link.poll(0.05)
            assert [m.get_type() for m in got] == ["HEARTBEAT"]
            assert link.counters()["drop_bad_signature"] == 1
    finally:
        tx.close()


def test_an_unwritable_signing_state_is_logged_once_and_never_raises(tmp_path, caplog):
    ro = tmp_path / "ro"
    ro.mkdir()
    port = free_port(socket.SOCK_DGRAM)
    key = bytes(range(32))
    link = Link(f"udpin:127.0.0.1:{port}", name="fc", signing_key=key,
                signing_state=ro / "missing-folder" / "state.json")
    try:
        for _ in range(3):
            link._signing_dirty = True
            link._signing_saved_at = -math.inf
            link.poll(0.0)
    finally:
        link.close()
    errors = [r for r in caplog.records if "cannot write the signing state" in r.message
              and r.levelname == "ERROR"]
    assert len(errors) == 1
