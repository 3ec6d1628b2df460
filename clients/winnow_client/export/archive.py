"""A byte-reproducible tar of a directory: sorted names, fixed times, owners and modes."""

from __future__ import annotations

import tarfile
from pathlib import Path


def pack(root: Path, out: Path, prefix: str) -> None:
    def clean(info: tarfile.TarInfo) -> tarfile.TarInfo:
        info.mtime = 0
        info.uid = info.gid = 0
        info.uname = info.gname = ""
        info.mode = 0o755 if info.isdir() else 0o644
        return info

    with tarfile.open(out, "w", format=tarfile.GNU_FORMAT) as tar:
        tar.add(root, arcname=prefix, recursive=False, filter=clean)
        for path in sorted(root.rglob("*"), key=lambda p: p.relative_to(root).as_posix()):
            arcname = f"{prefix}/{path.relative_to(root).as_posix()}"
            tar.add(path, arcname=arcname, recursive=False, filter=clean)
