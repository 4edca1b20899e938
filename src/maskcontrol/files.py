"""Atomic file writes, shared by every module that writes a file.

A file is first written under a unique temporary name in its own folder, then renamed onto its final name, so
a reader (or a crash) never sees half a file, and several processes writing the same path at once (the ranks of
a multi-process training run) never trip over each other's temporary files: the last rename wins.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from maskcontrol.errors import InputError


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a unique temporary path beside `path` (same suffix, so writers that go by it still work).

    On success the temporary file is renamed onto `path`; on any failure it is removed and `path` is left as
    it was (absent, or its old content). The folder must exist.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"cannot write {path}: folder {folder} does not exist")
    if path.is_dir():
        raise InputError(f"cannot write {path}: it is a folder")
    handle, temp_name = tempfile.mkstemp(dir=folder, prefix=f".{path.stem}.", suffix=f".partial{path.suffix}")
    os.close(handle)
    partial = Path(temp_name)
    try:
        yield partial
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, data: bytes | str) -> None:
    """Write `data` (text is written as UTF-8) to `path` atomically, flushed to disk before the rename."""
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_output(path) as partial, open(partial, "wb") as stream:
        stream.write(payload)
        stream.flush()
        os.fsync(stream.fileno())
