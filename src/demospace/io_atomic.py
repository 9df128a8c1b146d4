"""Crash-safe writes: files and whole folders are replaced by renames, never left half written.

A file is written to a temporary file in its folder, flushed to disk and renamed
onto its name (`atomic_path`, `atomic_write_bytes`, `atomic_write_json`); it gets the mode
a plain `open` would give it (0666 less the umask), not mkstemp's 0600. A
folder that must change as one unit (a checkpoint, a validation report) is built
in a temporary sibling and swapped in (`replace_folder`, `swap_folder`): the
previous folder is renamed aside to ``.<name>.old`` before the new one is renamed
into place, so a crash between the two renames leaves the previous one intact
there, where `find_intact` finds it and the next swap promotes it back.

Depends only on the standard library, so every layer can use it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary file beside `path` to write to; when the block ends without error it is
    synced to disk and renamed onto `path`, otherwise removed (`path` stays as it was)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp made it 0600 (a writer may have kept that)
        with open(tmp, "rb+") as f:  # writable: Windows refuses to flush a read-only handle
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def current_umask() -> int:
    """The process's umask (read from /proc where there is one: setting it to read it back
    is not thread-safe)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that a crash leaves the old file or the new one, never half of one."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_new(path: Path, data: bytes) -> bool:
    """Write `data` to `path` only if nothing is there yet (False, and nothing written, when something
    is): a file complete or absent, never two writers' halves. A hard link claims the name atomically;
    where the file system has none, an exclusive create does (complete unless the machine crashes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())
        try:
            os.link(tmp, path)
        except FileExistsError:
            return False
        except OSError:  # no hard links here (FAT, some network shares)
            try:
                with open(path, "xb") as f:
                    f.write(data)
            except FileExistsError:
                return False
        return True
    finally:
        Path(tmp).unlink(missing_ok=True)


def atomic_write_json(path: Path, obj: Any) -> None:
    """`obj` as indented JSON (arrays via ``tolist``, paths as strings), written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def previous_folder(target: Path) -> Path:
    """Where `swap_folder` keeps the previous `target` during a swap: ``.<name>.old`` beside it."""
    return target.with_name(f".{target.name}.old")


def swap_folder(new: Path, target: Path) -> None:
    """Rename folder `new` to `target`, replacing the folder there by renames.

    The previous `target` is renamed to `previous_folder(target)` first and deleted
    only after `new` is in place; a copy left there by a crash in the middle of an
    earlier swap (no `target`) is promoted back before anything else happens."""
    old = previous_folder(target)
    if not target.exists() and old.exists():
        os.replace(old, target)  # a crash mid-swap left the only intact copy in .old: promote it first
    shutil.rmtree(old, ignore_errors=True)
    if target.exists():
        os.replace(target, old)
    os.replace(new, target)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def replace_folder(target: Path) -> Iterator[Path]:
    """An empty temporary folder ``.<name>.tmp`` beside `target` to build the new contents
    in; when the block ends without error it is swapped in with `swap_folder`, otherwise
    removed (`target` stays as it was)."""
    target = Path(target)
    tmp = target.with_name(f".{target.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    swap_folder(tmp, target)


def find_intact(target: Path, marker: str) -> Path | None:
    """`target`, or the previous copy a crash in the middle of a swap left behind, whichever
    holds the file `marker` (checked in that order); None when neither does."""
    for p in (Path(target), previous_folder(Path(target))):
        if (p / marker).is_file():
            return p
    return None
