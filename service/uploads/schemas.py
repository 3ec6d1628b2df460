"""What a tus response says about an upload: its state as headers (the protocol carries no
body), from its row."""

from __future__ import annotations

from service.db.models import ResumableUpload
from service.uploads import tus
from service.uploads.tus import TUS


def state_headers(row: ResumableUpload) -> dict[str, str]:
    h = {
        **TUS,
        "Upload-Offset": str(row.received),
        "Upload-Length": str(row.length),
        "Cache-Control": "no-store",
    }
    if row.episode_id is None:
        h["Upload-Expires"] = tus.http_date(row.expires_at)
    else:
        h["Winnow-Episode-Id"] = row.episode_id
    if row.error is not None:
        # Complete but refused (its bytes are gone): a client resuming it must start anew.
        h["Winnow-Refused"] = "true"
    return h
