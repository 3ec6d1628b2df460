"""An incremental reader of a tar stream, for batch uploads: bytes in, members out.

It reads POSIX ustar headers, pax extended headers (a long `path`, a `size` past 8 GiB) and
GNU long names, as GNU tar, bsdtar and Python's tarfile write them, and hands each member's
bytes on as they arrive, so a batch costs one piece of memory whatever its size. Framing that
does not hold (a damaged header, a body that ends inside a member, bytes after the end of the
archive that are not zeros) is a `TarError`: the stream cannot be trusted from there on.
"""

from __future__ import annotations

import tarfile
from dataclasses import dataclass
from typing import Protocol

from service.ingest.scanner import what_it_is
from service.mcapio.format import MAGIC

BLOCK = 512
_MAX_EXTENDED = 1 << 20  # a pax header or GNU long name; real ones are a few hundred bytes

_FILE_TYPES = (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.CONTTYPE)
_SKIPPED_TYPES = (tarfile.DIRTYPE, tarfile.XGLTYPE, tarfile.GNUTYPE_LONGLINK)
_KIND_NAMES = {
    tarfile.SYMTYPE: "a symbolic link",
    tarfile.LNKTYPE: "a hard link",
    tarfile.CHRTYPE: "a character device",
    tarfile.BLKTYPE: "a block device",
    tarfile.FIFOTYPE: "a FIFO",
    tarfile.GNUTYPE_SPARSE: "a sparse file",
}


class TarError(Exception):
    """The stream is not a tar archive, or its framing breaks at `offset`."""


@dataclass(frozen=True)
class Member:
    name: str
    size: int
    # None for a regular file; otherwise what it is (a link, a device), which carries no bytes
    # to judge.
    not_a_file: str | None = None


class Handler(Protocol):
    def begin(self, member: Member) -> None: ...

    def data(self, piece: memoryview) -> None: ...

    def end(self) -> None: ...


_HEADER, _EXTENDED, _DATA, _PAD, _END = range(5)


class TarReader:
    """Feed bytes; regular files reach `handler` as begin, data..., end. Directories and
    global headers are stepped over; other entries (links, devices) get `begin` with
    `not_a_file` set and no data."""

    def __init__(self, handler: Handler) -> None:
        self.handler = handler
        self.offset = 0  # bytes consumed so far
        self.members = 0
        self._state = _HEADER
        self._buf = bytearray()
        self._need = BLOCK  # bytes the state still waits for
        self._pad = 0
        self._extended_type = b""
        self._next_name: str | None = None  # from a pax header or GNU long name
        self._next_size: int | None = None
        self._in_file = False
        self._size_seen = 0

    def feed(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        pos, end = 0, len(view)
        while pos < end:
            take = min(self._need, end - pos)
            piece = view[pos : pos + take]
            if self._state == _DATA:
                if self._in_file:
                    self.handler.data(piece)
            elif self._state == _END:
                if any(piece):
                    raise TarError(
                        f"bytes after the end of the tar archive at offset {self.offset}; "
                        "send one archive per request"
                    )
            elif self._state != _PAD:
                self._buf += piece
            pos += take
            self.offset += take
            self._need -= take
            if self._need == 0:
                self._advance()

    def finish(self) -> None:
        """The body has ended: it must end between members."""
        if self._state == _END or (self._state == _HEADER and not self._buf and self.offset):
            # Python's tarfile and GNU tar accept an archive whose end-of-archive blocks were
            # cut off at a member boundary; so does this.
            return
        if self.offset == 0:
            raise TarError("empty body: expected a tar archive of MCAP files")
        raise TarError(
            f"truncated tar archive: the body ends inside an entry after {self.offset} bytes"
        )

    def _advance(self) -> None:
        while self._need == 0 and self._state != _END:
            state = self._state
            if state == _HEADER:
                block = bytes(self._buf)
                self._buf.clear()
                self._on_header(block)
            elif state == _EXTENDED:
                content = bytes(self._buf)
                self._buf.clear()
                self._on_extended(content)
                self._padding(len(content))
            elif state == _DATA:
                if self._in_file:
                    self._in_file = False
                    self.handler.end()
                self._padding(self._size_seen)
            elif state == _PAD:
                self._state, self._need = _HEADER, BLOCK
        if self._state == _END:
            self._need = 1 << 62  # everything after is checked to be zeros

    def _padding(self, size: int) -> None:
        pad = -size % BLOCK
        if pad:
            self._state, self._need = _PAD, pad
        else:
            self._state, self._need = _HEADER, BLOCK

    def _on_header(self, block: bytes) -> None:
        at = self.offset - BLOCK
        if not any(block):  # an all-zero block: the end of the archive
            self._state = _END
            return
        try:
            info = tarfile.TarInfo.frombuf(block, "utf-8", "surrogateescape")
        except tarfile.HeaderError as exc:
            if at == 0:
                raise TarError("not a tar archive" + _looks_like(block)) from None
            raise TarError(f"a damaged tar header at offset {at} ({exc})") from None
        size = info.size if self._next_size is None else self._next_size
        if size < 0:
            raise TarError(f"the tar header at offset {at} gives a negative size")
        kind = info.type
        if kind in (tarfile.XHDTYPE, tarfile.SOLARIS_XHDTYPE, tarfile.GNUTYPE_LONGNAME):
            if size > _MAX_EXTENDED:
                raise TarError(f"an extended tar header of {size} bytes at offset {at}")
            self._extended_type = kind
            self._state, self._need = _EXTENDED, size
            return
        name = self._next_name if self._next_name is not None else info.name
        self._next_name = self._next_size = None
        self._size_seen = size
        if kind in _FILE_TYPES:
            self.members += 1
            self.handler.begin(Member(name, size))
            self._in_file = True
        elif kind not in _SKIPPED_TYPES:
            self.members += 1
            what = _KIND_NAMES.get(kind, f"a tar entry of type {kind!r}")
            self.handler.begin(Member(name, size, not_a_file=what))
        self._state, self._need = _DATA, size  # a size of 0 ends in `_advance`'s loop

    def _on_extended(self, content: bytes) -> None:
        if self._extended_type == tarfile.GNUTYPE_LONGNAME:
            self._next_name = content.rstrip(b"\0").decode("utf-8", "surrogateescape")
            return
        for key, value in _pax_records(content, self.offset):
            if key == "path":
                self._next_name = value
            elif key == "size":
                if not value.isdigit():
                    raise TarError(f"a pax header before offset {self.offset}: size {value!r}")
                self._next_size = int(value)


def _looks_like(head: bytes) -> str:
    if head.startswith(MAGIC):
        return " (it looks like one MCAP file: POST /episodes takes one file as the body)"
    return what_it_is(head[:16])


def _pax_records(content: bytes, offset: int) -> list[tuple[str, str]]:
    """`"<length> <key>=<value>\\n"` records (POSIX pax), in order."""
    out, pos = [], 0
    while pos < len(content):
        space = content.find(b" ", pos)
        length = content[pos:space]
        if space < 0 or not length.isdigit() or int(length) < 5:
            raise TarError(f"a damaged pax header before offset {offset}")
        stop = pos + int(length)
        record = content[space + 1 : stop]
        if stop > len(content) or not record.endswith(b"\n") or b"=" not in record:
            raise TarError(f"a damaged pax header before offset {offset}")
        key, _, value = record[:-1].partition(b"=")
        out.append(
            (key.decode("utf-8", "surrogateescape"), value.decode("utf-8", "surrogateescape"))
        )
        pos = stop
    return out
