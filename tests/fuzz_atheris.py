"""Coverage-guided fuzzing of the MCAP path with atheris, run by hand (not part of the suite).

    .venv/bin/pip install atheris
    mkdir -p /tmp/winnow-fuzz
    .venv/bin/python tests/fuzz_atheris.py -max_total_time=600 /tmp/winnow-fuzz

The first directory collects the inputs atheris finds interesting; tests/corpus/ (the seeds
and past crashers) is added as a read-only second one. Each input goes to the upload scanner
and, when the scanner accepts it, to the worker's decoder. The only allowed failures are the
ones Winnow reports to users (FormatError at upload, DecodeError in the worker); anything
else is a crash, and atheris writes the input that caused it to `crash-*`. Move those into
tests/corpus/: `tests/test_hostile.py` replays every file there on each run.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    import atheris

    with atheris.instrument_imports():
        from service.ingest.scanner import McapScanner
        from service.mcapio.decode import DecodeError, TopicMapping, decode_episode
        from service.mcapio.format import FormatError
        from service.mcapio.reader import Limits

    mapping = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}
    limits = Limits(max_chunk_bytes=16 << 20, max_record_bytes=16 << 20)
    scratch = Path(tempfile.mkdtemp(prefix="winnow-fuzz-")) / "input.mcap"

    def one(data: bytes) -> None:
        scanner = McapScanner(max_metadata_bytes=1 << 20)
        try:
            scanner.feed(data)
            scanner.finish()
        except FormatError:
            return
        scratch.write_bytes(data)
        try:
            decode_episode(scratch, mapping, limits)
        except DecodeError:
            return

    seeds = ROOT / "tests" / "corpus"
    if seeds.is_dir() and not any(a.startswith(str(seeds)) for a in sys.argv[1:]):
        sys.argv.append(str(seeds))
    atheris.Setup(sys.argv, one)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
