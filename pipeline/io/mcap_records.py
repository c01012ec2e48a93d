"""Bounded, exception-safe parsing of MCAP records (the container format, not the messages).

Every read is checked against the end of its buffer, so a corrupt length can never cause a
huge allocation or an ``IndexError``/``struct.error``: problems raise :class:`BadRecord`, which
the reader turns into the project's own errors. Only the records ttpipe needs are parsed.
See https://mcap.dev/spec for the format.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MAGIC",
    "BadRecord",
    "ChannelRec",
    "ChunkIndexRec",
    "ChunkRec",
    "Cursor",
    "Op",
    "SchemaRec",
]

MAGIC = b"\x89MCAP0\r\n"


class Op:
    """MCAP opcodes."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


class BadRecord(Exception):
    """A record that does not parse (internal; converted to a TtpipeError by the reader)."""


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class Cursor:
    """Sequential little-endian reader over ``buf[pos:end]`` that never reads past ``end``."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def _need(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise BadRecord(f"record field runs past its end ({n} bytes at {p}, end {self.end})")
        self.pos = p + n
        return p

    def u8(self) -> int:
        return self.buf[self._need(1)]

    def u16(self) -> int:
        return _U16.unpack_from(self.buf, self._need(2))[0]

    def u32(self) -> int:
        return _U32.unpack_from(self.buf, self._need(4))[0]

    def u64(self) -> int:
        return _U64.unpack_from(self.buf, self._need(8))[0]

    def raw(self, n: int) -> bytes:
        p = self._need(n)
        return bytes(self.buf[p : p + n])

    def span(self, n: int) -> tuple[int, int]:
        """(start, stop) of the next ``n`` bytes, without copying them."""
        p = self._need(n)
        return p, p + n

    def string(self) -> str:
        data = self.raw(self.u32())
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            raise BadRecord("string is not valid UTF-8") from None

    def block(self) -> Cursor:
        """A cursor over the next u32-length-prefixed block (a map's body); skips it here."""
        size = self.u32()
        return Cursor(self.buf, self.pos, self._need(size) + size)

    def string_map(self) -> dict[str, str]:
        sub = self.block()
        out = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out

    def record(self) -> tuple[int, int, int]:
        """Next record header: (opcode, body start, body end); checks the length fits."""
        op = self.u8()
        length = self.u64()
        start = self._need(length)
        return op, start, start + length


@dataclass
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes

    @classmethod
    def parse(cls, c: Cursor) -> SchemaRec:
        sid, name, enc = c.u16(), c.string(), c.string()
        return cls(sid, name, enc, c.raw(c.u32()))


@dataclass
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]

    @classmethod
    def parse(cls, c: Cursor) -> ChannelRec:
        cid, sid = c.u16(), c.u16()
        topic, enc = c.string(), c.string()
        return cls(cid, sid, topic, enc, c.string_map())


@dataclass
class ChunkRec:
    """A Chunk record located in a file: header fields and the span of its records bytes."""

    offset: int
    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    data: tuple[int, int]
    #: channel id -> file offset of its MessageIndex record (may be empty)
    message_index: dict[int, int] = field(default_factory=dict)

    @classmethod
    def parse(cls, c: Cursor, offset: int) -> ChunkRec:
        t0, t1, usize, crc = c.u64(), c.u64(), c.u64(), c.u32()
        comp = c.string()
        return cls(offset, t0, t1, usize, crc, comp, c.span(c.u64()))


@dataclass
class ChunkIndexRec:
    chunk_offset: int
    chunk_length: int
    message_index: dict[int, int]
    compression: str
    compressed_size: int
    uncompressed_size: int

    @classmethod
    def parse(cls, c: Cursor) -> ChunkIndexRec:
        c.u64()
        c.u64()
        off, length = c.u64(), c.u64()
        sub = c.block()
        mi = {}
        while sub.pos < sub.end:
            cid = sub.u16()
            mi[cid] = sub.u64()
        c.u64()  # message index length
        comp = c.string()
        return cls(off, length, mi, comp, c.u64(), c.u64())


def parse_message_index(c: Cursor) -> tuple[int, np.ndarray]:
    """(channel id, (K,) int64 record offsets in the uncompressed chunk) of a MessageIndex."""
    cid = c.u16()
    start, stop = c.span(c.u32())
    if (stop - start) % 16:
        raise BadRecord("message index size is not a multiple of 16")
    pairs = np.frombuffer(c.buf, dtype="<u8", count=(stop - start) // 8, offset=start)
    return cid, pairs[1::2].astype(np.int64)


def parse_statistics_counts(c: Cursor) -> dict[int, int]:
    """Channel id -> message count from a Statistics record."""
    c.u64()
    c.u16()
    for _ in range(4):
        c.u32()
    c.u64()
    c.u64()
    sub = c.block()
    out = {}
    while sub.pos < sub.end:
        cid = sub.u16()
        out[cid] = sub.u64()
    return out
