"""The tactile serial reader on a virtual serial port (a pty) replaying recorded frames."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from vitas.robot.serial_reader import MARKER, FrameParser, TactileSerialReader, crc16_ccitt


def frames(n, seed=0, hi=150):
    # counts < 0xAA: no false marker inside a payload (real data may hold one; see the docstring)
    return [np.random.default_rng(seed + i).integers(0, hi, (16, 16)).astype(np.uint16) for i in range(n)]


def stream(parser, good, checksum):
    """Bytes: good frames, with garbage, a truncated frame and (checksum) corrupt frames between."""
    out, expected, n_bad = b"", [], 0
    for i, f in enumerate(good):
        if i == 3:
            out += b"\x01\x02garbage\xaa"  # noise between frames (a lone 0xAA too)
            if not checksum:  # without a CRC the frame before the noise cannot be trusted
                expected.pop()
                n_bad += 1
        if i == 5:
            out += parser.encode(f)[:100]  # truncated frame
            n_bad += 1
        if i == 8 and checksum:
            bad = bytearray(parser.encode(f))
            bad[40] ^= 0x01  # one corrupt payload byte: the CRC catches it
            out += bytes(bad)
            n_bad += 1
        out += parser.encode(f)
        expected.append(f)
    return out, expected, n_bad


def test_crc_known_answer():
    assert crc16_ccitt(b"123456789") == 0x29B1


@pytest.mark.parametrize("checksum,bpc", [(False, 1), (True, 1), (True, 2)])
def test_parser_resyncs_in_any_chunking(checksum, bpc):
    p = FrameParser(bytes_per_count=bpc, checksum=checksum)
    data, expected, n_bad = stream(p, frames(12), checksum)
    for size in (1, 7, 300, len(data)):
        q = FrameParser(bytes_per_count=bpc, checksum=checksum)
        got = [f for i in range(0, len(data), size) for f in q.feed(data[i : i + size])] + q.flush()
        assert len(got) == len(expected) and all((a == b).all() for a, b in zip(got, expected))
        assert q.stats["frames"] == len(expected) and q.stats["bad_frames"] == n_bad


def test_trailing_truncated_frame_is_counted():
    p = FrameParser()
    f = frames(2)
    got = p.feed(p.encode(f[0]) + p.encode(f[1])[:50]) + p.flush()
    assert len(got) == 1 and (got[0] == f[0]).all() and p.stats["bad_frames"] == 1


@pytest.mark.parametrize("checksum", [False, True])
def test_reader_on_a_pty(checksum):
    master, slave = os.openpty()
    name = os.ttyname(slave)
    parser = FrameParser(checksum=checksum)
    data, expected, n_bad = stream(parser, frames(20, seed=3), checksum)
    reader = TactileSerialReader(name, parser=parser)  # sets raw mode before any byte is sent
    os.close(slave)

    def replay():
        for i in range(0, len(data), 97):  # chunks, paced like a device
            os.write(master, data[i : i + 97])
            time.sleep(0.001)
        time.sleep(0.05)
        os.close(master)

    th = threading.Thread(target=replay)
    th.start()
    with reader:
        got = list(reader.read_frames(timeout=2.0))
    th.join()
    assert [t for t, _ in got] == sorted(t for t, _ in got)
    assert len(got) == len(expected)
    assert all((f == e).all() for (_, f), e in zip(got, expected))
    assert reader.stats["bad_frames"] == n_bad and reader.stats["skipped_bytes"] > 0


def test_marker_constant():
    assert MARKER == b"\xaa\x55"
