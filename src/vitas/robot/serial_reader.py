"""A reader for FlexiTac / 3D-ViTaC style tactile pads over a serial port (no pyserial needed).

Framing, as in FlexiTac's reference reader (FlexiTac/FlexiTac ``fast_32_16.py``, 2 Mbaud): each
frame is the marker ``AA 55`` followed by rows x cols raw counts, one byte each, row-major; there
is no length field and no checksum. vitas adds two optional, documented extensions: ``bytes_per
_count=2`` (little-endian uint16 counts) and ``checksum=True`` (a CRC-16/CCITT-FALSE of the
payload, 2 bytes little-endian, after it). Resync rules:

* bytes before a marker are skipped (counted in ``stats["skipped_bytes"]``);
* without ``checksum`` a frame is accepted only when the bytes right after it are the next marker
  (or, at the end of the stream / ``flush()``, nothing): a truncated frame is followed by
  misaligned bytes and is dropped (``stats["bad_frames"]``), and the search restarts one byte
  after its marker. The price: a good frame followed by noise is dropped too, and a corrupted
  payload byte cannot be detected (only corrupted framing can); a false marker inside a payload
  (counts 0xAA 0x55 in a row) while resyncing passes only if a marker also follows it by chance;
* with ``checksum`` a frame is accepted when its CRC matches (no look-ahead), else dropped
  (``stats["bad_frames"]``) and the search restarts one byte after its marker.

``TactileSerialReader(path).read_frames()`` yields ``(host_time, counts [rows, cols])`` with the
host ``time.monotonic()`` at which the frame's last byte was read.
"""

from __future__ import annotations

import os
import select
import termios
import time
import tty
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Self

import numpy as np

MARKER = b"\xaa\x55"


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@dataclass
class FrameParser:
    """Byte stream -> frames of raw counts (see the module docstring for the framing)."""

    rows: int = 16
    cols: int = 16
    bytes_per_count: int = 1
    checksum: bool = False
    max_buffer: int = 1 << 16
    stats: dict[str, int] = field(default_factory=lambda: {"frames": 0, "bad_frames": 0, "skipped_bytes": 0})

    def __post_init__(self) -> None:
        if self.bytes_per_count not in (1, 2):
            raise ValueError(f"bytes_per_count={self.bytes_per_count} is invalid; allowed: 1, 2")
        self._buf = bytearray()
        self.payload = self.rows * self.cols * self.bytes_per_count
        self.frame_len = len(MARKER) + self.payload + (2 if self.checksum else 0)

    def encode(self, counts: np.ndarray) -> bytes:
        """One frame's bytes for counts [rows, cols] (for tests and simulators)."""
        dt = np.uint8 if self.bytes_per_count == 1 else np.dtype("<u2")
        payload = np.asarray(counts).astype(dt).tobytes()
        crc = crc16_ccitt(payload).to_bytes(2, "little") if self.checksum else b""
        return MARKER + payload + crc

    def _decode(self, payload: bytes) -> np.ndarray:
        dt = np.uint8 if self.bytes_per_count == 1 else np.dtype("<u2")
        return np.frombuffer(payload, dt).reshape(self.rows, self.cols).astype(np.uint16)

    def feed(self, chunk: bytes, final: bool = False) -> list[np.ndarray]:
        """Add bytes; return every frame completed (``final``: the stream ended after them)."""
        b = self._buf
        b.extend(chunk)
        out = []
        while True:
            i = b.find(MARKER)
            if i < 0:
                keep = 1 if b[-1:] == MARKER[:1] else 0
                self.stats["skipped_bytes"] += len(b) - keep
                del b[: len(b) - keep]
                break
            if i:
                self.stats["skipped_bytes"] += i
                del b[:i]
            if len(b) < self.frame_len:
                if final and len(b):
                    self.stats["bad_frames"] += 1  # truncated at the end of the stream
                    del b[:]
                break
            payload = bytes(b[len(MARKER) : len(MARKER) + self.payload])
            if self.checksum:  # the CRC alone decides
                crc = int.from_bytes(b[len(MARKER) + self.payload : self.frame_len], "little")
                ok = crc == crc16_ccitt(payload)
            else:  # no CRC: the next marker must follow right after the payload
                nxt = b[self.frame_len : self.frame_len + len(MARKER)]
                if len(nxt) < len(MARKER) and not final and nxt == MARKER[: len(nxt)]:
                    break  # wait for the next marker to confirm this frame's end
                ok = nxt == MARKER or (final and not nxt)
            if ok:
                out.append(self._decode(payload))
                self.stats["frames"] += 1
                del b[: self.frame_len]
            else:  # truncated or corrupt: resync one byte after this marker
                self.stats["bad_frames"] += 1
                del b[:1]
        if len(b) > self.max_buffer:
            self.stats["skipped_bytes"] += len(b) - self.max_buffer
            del b[: len(b) - self.max_buffer]
        return out

    def flush(self) -> list[np.ndarray]:
        """The stream ended: emit a last complete frame (not followed by a marker)."""
        return self.feed(b"", final=True)


_BAUD = {b: getattr(termios, f"B{b}") for b in (9600, 115200, 230400, 460800, 921600, 1000000,
                                                 2000000) if hasattr(termios, f"B{b}")}


class TactileSerialReader:
    """Frames from a serial device (or a pty): raw 8N1, ``baud`` (FlexiTac: 2_000_000)."""

    def __init__(self, path: str, baud: int = 2_000_000, parser: FrameParser | None = None) -> None:
        self.parser = parser or FrameParser()
        self.fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(self.fd)
            if baud in _BAUD:
                attrs = termios.tcgetattr(self.fd)
                attrs[4] = attrs[5] = _BAUD[baud]
                termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # not a terminal (a plain file or pipe): read bytes as they are

    @property
    def stats(self) -> dict[str, int]:
        return self.parser.stats

    def read_frames(self, timeout: float = 1.0, max_frames: int | None = None
                    ) -> Iterator[tuple[float, np.ndarray]]:
        """Yield (host time, counts) until ``timeout`` s pass without a byte (or EOF)."""
        n = 0
        while max_frames is None or n < max_frames:
            r, _, _ = select.select([self.fd], [], [], timeout)
            chunk = b""
            if r:
                try:
                    chunk = os.read(self.fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:  # EIO: the other end of a pty closed
                    chunk = b""
            now = time.monotonic()
            frames = self.parser.feed(chunk) if chunk else self.parser.flush()
            for f in frames:
                yield now, f
                n += 1
            if not chunk:
                return

    def close(self) -> None:
        os.close(self.fd)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
