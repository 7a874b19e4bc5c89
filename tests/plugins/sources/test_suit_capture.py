"""The suit framing (SPEC section 7) and its capture sources, suit+udp / suit+usb (also hub+udp / hub+usb).

UDP runs over real loopback sockets and the recordings are real MCAP files.
The USB capture test uses ``tests/usb_double.py``, a pyusb backend double,
because no USB hardware exists on the test machine.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import msgpack
import pytest
from _waiting import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from usb_double import FakeUsbBackend, FakeUsbDevice

from axisbridge.errors import ConfigError
from axisbridge.model.frame import Frame
from axisbridge.model.states import SourceState
from axisbridge.plugin.registry import source_from_uri
from axisbridge.protocols.crc import make_crc8
from axisbridge.protocols.suit_frame import SuitFrameDecoder, encode_suit_frame
from axisbridge_plugins.sources.suit_capture import (
    RAW_TOPIC,
    HubUdpCaptureSource,
    HubUsbCaptureSource,
    SuitUdpCaptureSource,
    SuitUsbCaptureSource,
)
from axisbridge_simulator.sensors_wire import send_udp_bytes

TIMEOUT = 15.0


def imu_frame(node: int, k: int) -> bytes:
    """A 0x09 IMU data frame (31 undecoded payload bytes) from module ``node`` to the suit's hub node (0xC0)."""
    payload = bytes((k + i) & 0xFF for i in range(31))
    return encode_suit_frame(0x09, k & 0xFF, node, 0xC0, payload)


# -- the decoder ---------------------------------------------------------------


def test_decoder_fixed_and_variable_frames_with_resync() -> None:
    call = encode_suit_frame(0x01, 7, 0xA0, 0xC0, b"\x10\xfe\x20")  # 0xFE inside a variable payload
    ack = encode_suit_frame(0x02, 7, 0xC0, 0xA0)
    imu = imu_frame(0x5A, 3)
    assert imu[0] == 0xFD and imu[-1] == 0xFE and len(imu) == 38
    stream = b"\x00\x13garbage" + call + imu + b"\xfd\x09\x01" + ack + imu_frame(0x01, 4)
    dec = SuitFrameDecoder()
    got = []
    for i in range(0, len(stream), 5):
        got += dec.feed(stream[i : i + 5])
    got += dec.feed(b"", final=True)
    assert [f.type_name for f in got] == ["call", "imu", "ack", "imu"]
    assert got[0].payload == b"\x10\xfe\x20" and got[0].transaction == 7 and got[0].source == 0xA0
    assert got[1].source == 0x5A and got[1].destination == 0xC0 and len(got[1].payload) == 31
    assert got[1].crc_ok is None  # recorded, not enforced
    assert got[1].raw == imu
    assert dec.framing_errors == 1  # the stray "FD 09 01"
    assert dec.skipped_bytes == len(b"\x00\x13garbage") + 3
    assert dec.by_type == {"call": 1, "imu": 2, "ack": 1}


def test_decoder_enforces_a_pluggable_crc() -> None:
    good = imu_frame(0x02, 1)
    bad = bytearray(imu_frame(0x03, 2))
    bad[10] ^= 0x40
    dec = SuitFrameDecoder(crc_check=make_crc8(0x07))
    got = dec.feed_datagram(good + bytes(bad) + imu_frame(0x04, 3))
    assert [f.source for f in got] == [0x02, 0x04]
    assert all(f.crc_ok for f in got)
    assert dec.crc_errors == 1 and dec.frames == 2
    assert dec.skipped_bytes == len(bad)  # the damaged frame's 38 bytes are counted as skipped, nothing else
    # without a check the damaged frame is kept, CRC byte recorded as sent
    plain = SuitFrameDecoder().feed_datagram(bytes(bad))
    assert len(plain) == 1 and plain[0].crc == bad[-2] and plain[0].crc_ok is None


def test_decoder_truncated_datagram_and_overlong_frame() -> None:
    dec = SuitFrameDecoder()
    assert dec.feed_datagram(imu_frame(0x01, 1)[:20]) == []
    assert dec.framing_errors == 1 and dec.skipped_bytes == 20
    dec = SuitFrameDecoder(max_frame_bytes=64)
    junk = b"\xfd\x04\x01\x02\x03" + bytes(range(1, 100))  # a 'data' frame that never ends
    got = dec.feed(junk + imu_frame(0x24, 9))
    assert [f.source for f in got] == [0x24]
    assert dec.framing_errors >= 1


# -- capture sources -------------------------------------------------------------


def read_capture(path: Path) -> list[tuple[str, str, int, dict]]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [
            (ch.topic, ch.message_encoding, msg.log_time, msgpack.unpackb(msg.data, raw=False))
            for _schema, ch, msg in reader.iter_messages()
        ]


async def run_source(src: SuitUdpCaptureSource | SuitUsbCaptureSource) -> tuple[asyncio.Task[None], list[Frame]]:
    yielded: list[Frame] = []

    async def consume() -> None:
        async for f in src.frames():
            yielded.append(f)

    return asyncio.get_running_loop().create_task(consume()), yielded


async def test_udp_capture_records_raw_frames_to_mcap(tmp_path: Path) -> None:
    out = tmp_path / "cap.mcap"
    src = source_from_uri(f"hub+udp://127.0.0.1:0?out={out}")
    assert isinstance(src, SuitUdpCaptureSource)
    task, yielded = await run_source(src)
    await wait_until(lambda: src.address is not None and src.address[1] != 0, "the socket to bind")
    host, port = src.address
    nodes = [0x01, 0x02, 0x5A]
    datagrams = [imu_frame(n, k) for k in range(10) for n in nodes]
    datagrams.append(encode_suit_frame(0x03, 1, 0xC0, 0xA0, b"\x01\x02") + encode_suit_frame(0x02, 1, 0xC0, 0xA0))
    datagrams.append(b"\xfd\x09\x01\x02")  # truncated
    await send_udp_bytes(datagrams, host, port, rate_hz=500.0)
    await wait_until(lambda: src.decoder.frames == 32 and src.decoder.framing_errors == 1, "32 frames")
    stats = src.stats()
    assert stats["state"] == SourceState.STREAMING and stats["by_type"] == {"imu": 30, "value": 1, "ack": 1}
    assert stats["recorded"] == 32 and stats["chunks"] == 32
    await src.close()
    await asyncio.wait_for(task, TIMEOUT)
    assert yielded == []  # no pose is claimed from suit frames

    msgs = read_capture(out)
    assert len(msgs) == 32
    topic, encoding, log_time, body = msgs[0]
    assert topic == RAW_TOPIC and encoding == "msgpack"
    assert body["v"] == 1 and body["type"] == 0x09 and body["source"] == 0x01 and body["destination"] == 0xC0
    assert body["payload"] == bytes(range(31)) and isinstance(body["payload"], bytes)
    assert body["crc"] == imu_frame(0x01, 0)[-2] and body["crc_ok"] is None
    assert log_time == body["stamp_ns"]
    assert [m[3]["seq"] for m in msgs] == list(range(32))
    assert sorted({m[3]["source"] for m in msgs[:30]}) == nodes
    assert msgs[30][3]["type"] == 0x03 and msgs[30][3]["payload"] == b"\x01\x02"


async def test_usb_capture_through_backend_double(tmp_path: Path) -> None:
    fake = FakeUsbDevice()
    out = tmp_path / "usb.mcap"
    src = SuitUsbCaptureSource(vid=f"{fake.vid:04x}", pid=f"{fake.pid:04x}", out=str(out), crc8="0x07", backend=FakeUsbBackend(fake))
    task, yielded = await run_source(src)
    stream = b"".join(imu_frame(0x7F, k) for k in range(6))
    for i in range(0, len(stream), 64):
        fake.send(stream[i : i + 64])
    await wait_until(lambda: src.decoder.frames == 6, "6 frames")
    fake.unplug()
    await wait_until(lambda: src.stats()["state"] == SourceState.RECONNECTING, "reconnecting")
    fake.plug()
    await wait_until(lambda: src.stats()["reconnects"] == 1, "the reconnect")
    fake.send(imu_frame(0x80, 99))
    await wait_until(lambda: src.decoder.frames == 7, "7 frames")
    await src.close()
    await asyncio.wait_for(task, TIMEOUT)
    assert yielded == []
    msgs = read_capture(out)
    assert [m[3]["source"] for m in msgs] == [0x7F] * 6 + [0x80]
    assert all(m[3]["crc_ok"] is True for m in msgs)  # crc8=0x07 enforced (our simulator's CRC)


def test_capture_options_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="hub\\+usb:VID:PID"):
        source_from_uri("hub+usb:1234")
    with pytest.raises(ConfigError, match="hexadecimal"):
        source_from_uri("hub+usb:12zz:0001")
    with pytest.raises(ConfigError, match="crc8"):
        source_from_uri("hub+udp://127.0.0.1:0?crc8=seven")
    with pytest.raises(ConfigError, match="unknown option"):
        source_from_uri("hub+udp://127.0.0.1:0?colour=red")
    src = source_from_uri("hub+usb:0483:5740?endpoint=0x82&interface=1")
    assert isinstance(src, SuitUsbCaptureSource)
    assert (src.vid, src.pid, src.endpoint, src.interface) == (0x0483, 0x5740, 0x82, 1)
    udp = source_from_uri("hub+udp://0.0.0.0")
    assert isinstance(udp, SuitUdpCaptureSource) and udp.port == 7009


@pytest.mark.parametrize(
    ("uri", "cls", "shown"),
    [
        ("suit+udp://127.0.0.1:0", SuitUdpCaptureSource, "suit+udp://127.0.0.1:0"),
        ("hub+udp://127.0.0.1:0", HubUdpCaptureSource, "hub+udp://127.0.0.1:0"),
        ("suit+usb:0483:5740", SuitUsbCaptureSource, "suit+usb:0483:5740"),
        ("hub+usb:0483:5740", HubUsbCaptureSource, "hub+usb:0483:5740"),
    ],
)
def test_both_schemes_build_the_capture_and_show_the_scheme_given(uri: str, cls: type, shown: str) -> None:
    src = source_from_uri(uri)
    assert type(src) is cls and src.describe() == shown and type(src).plugin_name == uri.split(":")[0]
    if "udp" in uri:
        assert src.listens == [shown]
        assert isinstance(src, SuitUdpCaptureSource)
    else:
        assert isinstance(src, SuitUsbCaptureSource)


def test_usb_uri_errors_name_the_scheme_given() -> None:
    with pytest.raises(ConfigError, match="suit\\+usb:VID:PID"):
        source_from_uri("suit+usb:1234")


async def test_unwritable_capture_file_is_a_config_error(tmp_path: Path) -> None:
    src = SuitUdpCaptureSource("127.0.0.1", 0, out=str(tmp_path / "no" / "such" / "dir" / "x.mcap"))
    with pytest.raises(ConfigError, match="cannot write"):
        async for _ in src.frames():
            pass
    await src.close()


@settings(max_examples=80, deadline=None)
@given(st.lists(st.binary(max_size=40) | st.builds(imu_frame, st.sampled_from([0x01, 0x48, 0x81]), st.integers(0, 255)), max_size=12))
def test_decoder_accounts_for_every_byte_and_never_raises(pieces: list[bytes]) -> None:
    data = b"".join(pieces)
    dec = SuitFrameDecoder()
    frames = dec.feed_datagram(data)
    assert sum(len(f.raw) for f in frames) + dec.skipped_bytes == len(data)
    assert dec.frames == len(frames)
    for f in frames:
        assert f.raw[0] == 0xFD and f.raw[-1] == 0xFE
