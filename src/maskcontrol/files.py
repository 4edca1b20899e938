"""Safe file access shared by every module: atomic writes, bounded JSON reading, checked .npy reading.

Writes: a file is first written under a unique temporary name in its own folder, then renamed onto its final
name, so a reader (or a crash) never sees half a file, and several processes writing the same path at once
(the ranks of a multi-process training run) never trip over each other's temporary files: the last rename
wins. The file gets the permissions of any new file of the user (0666 less the umask), not the 0600 of a
temporary file.

Reads: user files are size-checked before they are parsed, JSON errors of every kind (syntax, encoding,
nesting, huge integers) become one `InputError` line, and a .npy header is checked against the file size
before NumPy allocates the array it declares; pickled arrays are never loaded.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from maskcontrol.errors import MAX_QUOTED_CHARS, InputError, one_line


def _umask() -> int:
    """The process umask, read without changing it where the system tells it (os.umask would set it for a
    moment, a race with other threads creating files)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def normal_permissions(path: str | Path) -> None:
    """Give `path` the permissions a new file (0666) or folder (0777) of the user gets, less the umask.

    Temporary files and folders (and some writers, e.g. safetensors) are created private (0600/0700); a file
    renamed into place from one should read like any other file the user writes.
    """
    path = Path(path)
    os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~_umask())


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a unique temporary path beside `path` (same suffix, so writers that go by it still work).

    On success the temporary file gets a normal file's permissions and is renamed onto `path`; on any failure
    it is removed and `path` is left as it was (absent, or its old content). The folder must exist.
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
        normal_permissions(partial)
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


def save_npy(path: str | Path, array: np.ndarray) -> None:
    """Write one array as .npy (no pickles), atomically."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    atomic_write(path, buffer.getvalue())


def read_json(path: str | Path, what: str, *, max_bytes: int | None = None) -> Any:
    """The parsed JSON of `path`; InputError naming `what` (e.g. "control file") if it is missing, larger
    than `max_bytes`, not UTF-8, not valid JSON, nested too deeply or holds an integer too long to convert."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    size = path.stat().st_size
    if max_bytes is not None and size > max_bytes:
        limit = f"{max_bytes // (1024 * 1024)} MB" if max_bytes >= 1024 * 1024 else f"{max_bytes // 1024} KB"
        raise InputError(f"{what} {path} is larger than {limit}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except ValueError as error:  # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
        raise InputError(f"{what} {path} is not valid JSON: {one_line(error, MAX_QUOTED_CHARS)}") from None
    except RecursionError:
        raise InputError(f"{what} {path} is nested too deeply") from None
    except OSError as error:
        raise InputError(f"cannot read {what} {path}: {one_line(error.strerror or error)}") from None


def check_npy_header(path: str | Path) -> None:
    """InputError unless `path` is a .npy file whose header declares no more data than the file holds.

    np.load allocates the declared shape before reading, so a 100-byte file declaring (10**11, 22, 3) would
    raise MemoryError (or exhaust memory): the header is read and checked first. Object (pickled) arrays pass
    here; `load_npy` refuses them.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise InputError(f"{path}: the file is empty")
    with path.open("rb") as stream:
        if stream.read(6) != b"\x93NUMPY":
            raise InputError(f"{path}: not a readable .npy array (no NumPy header; save arrays with np.save)")
        stream.seek(0)
        try:
            version = np.lib.format.read_magic(stream)
            fmt = np.lib.format
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(stream)
        except (ValueError, EOFError, SyntaxError, TypeError, OverflowError, MemoryError) as error:
            raise InputError(
                f"{path}: not a readable .npy array (bad header: {one_line(error, 150)})"
            ) from None
        data_bytes = size - stream.tell()
    if dtype.hasobject:
        return
    declared = math.prod(int(n) for n in shape) * dtype.itemsize
    if declared > data_bytes:
        raise InputError(
            f"{path}: not a readable .npy array (truncated or corrupt: the header declares shape "
            f"{tuple(shape)} of {dtype}, {declared} bytes, the file holds {data_bytes})"
        )


def load_npy(path: str | Path) -> np.ndarray:
    """One array saved with np.save, header-checked first (`check_npy_header`), never unpickled."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"array file not found: {path}")
    check_npy_header(path)
    try:
        array = np.load(path, allow_pickle=False)
    except ValueError as error:
        message = str(error)
        if "pickle" in message.lower():
            raise InputError(
                f"{path}: holds pickled Python objects, which are not loaded for safety; "
                "save a plain numeric array with np.save"
            ) from None
        raise InputError(f"{path}: not a readable .npy array (truncated or corrupt: {message})") from None
    except (EOFError, OSError, zipfile.BadZipFile) as error:
        raise InputError(f"{path}: not a readable .npy array (truncated or corrupt: {error})") from None
    if not isinstance(array, np.ndarray):
        raise InputError(f"{path}: expected a single array saved with np.save, not an archive")
    return array
