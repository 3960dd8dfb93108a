"""Replacing a file whole: the new bytes go to a temporary file beside it, renamed onto it at once.

The one primitive behind every file the project writes that a reader, a failed run or another
process writing the same name must never see half of: the models compiled ahead of time
(``dmservo/build/aot.py``), the master's compiled loop (``orchestrator.compiled``), the compiled FMU
binaries, the sweep's part files, and, through
``orchestrator.fileio.AtomicOutput`` (which adds the checks a user's destination needs:
devices and FIFOs written through, folders refused, permission bits kept), every result file.

* The temporary file is ``.<name>.<8 hex digits>.partial`` in the destination's folder: the
  same file system, so the rename is atomic; hidden, so that globs of the real files skip it;
  random, so that processes writing the same destination at once never share one.
* It is created new (``O_CREAT | O_EXCL | O_NOFOLLOW``) with mode 0666: the kernel applies the
  umask and the folder's default ACL, as ``open()`` would; a link planted at its name is refused.
* A destination that is a symbolic link is replaced itself, not its target: callers that follow
  links (``AtomicOutput``) pass the resolved path.
* The caller, or a program it runs (a compiler's ``-o``), fills it; :func:`replacing` renames it
  onto the destination only when that succeeded, and removes it otherwise.

This module ships inside the FMUs (``fmus.plant`` uses it): standard library only.
"""
from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import Iterator

__all__ = ["new_partial", "put_in_place", "replacing", "replace_bytes"]

#: the suffix of a temporary file that has not been renamed into place (a crash leaves it behind)
PARTIAL_SUFFIX = ".partial"


def new_partial(target: Path | str) -> tuple[int, Path]:
    """A new, empty temporary file beside ``target`` (its folder made if missing), open for writing:
    (file descriptor, path)."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    while True:
        partial = target.parent / f".{target.name}.{secrets.token_hex(4)}{PARTIAL_SUFFIX}"
        try:
            return os.open(partial, flags, 0o666), partial  # the kernel applies the umask
        except FileExistsError:  # another writer drew the same name: draw again
            continue


def put_in_place(partial: Path | str, target: Path | str, *, mode: int | None = None,
                 fsync: bool = False) -> Path:
    """Rename the complete, closed ``partial`` onto ``target`` in one step.  ``mode``: permission
    bits to give it first (else it keeps those it was created with); ``fsync``: its bytes reach
    the disk before it has its name, so that a power cut leaves the old file or the new one,
    never an empty one."""
    if mode is not None:
        os.chmod(partial, mode)
    if fsync:
        fd = os.open(partial, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    os.replace(partial, target)
    return Path(target)


@contextlib.contextmanager
def replacing(target: Path | str, *, mode: int | None = None, fsync: bool = False) -> Iterator[Path]:
    """``with replacing(target) as partial:`` write ``partial`` (a new, empty file beside
    ``target``; by path, so that a library or a program can write it); when the block ends
    normally it becomes ``target`` (:func:`put_in_place` with ``mode`` and ``fsync``), when it
    raises it is removed and ``target`` is untouched."""
    fd, partial = new_partial(target)
    os.close(fd)
    try:
        yield partial
        put_in_place(partial, target, mode=mode, fsync=fsync)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


def replace_bytes(target: Path | str, data: bytes, *, mode: int | None = None, fsync: bool = False) -> Path:
    """Replace ``target`` with ``data`` whole (:func:`replacing`)."""
    with replacing(target, mode=mode, fsync=fsync) as partial:
        with open(partial, "wb") as f:
            f.write(data)
    return Path(target)
