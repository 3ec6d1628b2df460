"""Bounded chunk decompression with CRC checks.

A chunk's declared uncompressed size is only a claim: the decompressor is capped at the limit
whatever the file says, so a small chunk cannot inflate into gigabytes of memory.
"""

from __future__ import annotations

import io
import zlib

import lz4.frame
import zstandard

from service.mcapio.format import COMPRESSIONS, FormatError


def decompress(
    compression: str, data: bytes, *, declared_size: int, declared_crc: int, limit: int
) -> bytes:
    if compression not in COMPRESSIONS:
        raise FormatError(
            f"chunk compression {compression!r} is not one the MCAP spec defines "
            f"({', '.join(repr(c) for c in COMPRESSIONS)})"
        )
    if declared_size > limit:
        raise FormatError(
            f"chunk declares {declared_size} uncompressed bytes; the limit is {limit} "
            "(WINNOW_MAX_CHUNK_BYTES)"
        )
    if compression == "":
        out = data
    elif compression == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
        try:
            out = reader.read(declared_size + 1)
        except zstandard.ZstdError as exc:
            raise FormatError(f"zstd chunk does not decompress: {exc}") from None
    else:
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=declared_size + 1)
        except RuntimeError as exc:
            raise FormatError(f"lz4 chunk does not decompress: {exc}") from None
    if len(out) > declared_size:
        # Inflation stops one byte past the declared size, so a lying chunk costs no more
        # memory than an honest one of that size (and never more than the limit).
        raise FormatError(
            f"chunk decompresses past its declared {declared_size} bytes (a decompression "
            f"bomb or a corrupt chunk; the limit is {limit})"
        )
    if len(out) != declared_size:
        raise FormatError(f"chunk decompressed to {len(out)} bytes but declares {declared_size}")
    if declared_crc != 0 and zlib.crc32(out) != declared_crc:
        raise FormatError("chunk CRC mismatch: the uncompressed records are corrupt")
    return out
