"""Writing result files: whole or not at all, with the user's umask, never over a device.

Every file the project writes for a user (the master's CSV, the packed SSPs, the built FMUs, the
paper's report) goes through :class:`AtomicOutput`: the bytes go to a temporary file beside the
destination, renamed into place only when the writer commits, so a reader (or a failed run)
never sees half a file and a failed run leaves the previous file untouched.  The temporary file
and the rename are ``dmservo_fmu_common.atomic``'s (shared with the files written inside the
FMUs); what this module adds are the checks a user's destination needs.

Decisions (issue 11, item 6):

* **New files get the umask**: the temporary file is created with mode 0666 and the kernel
  applies the umask (and a folder's default ACL), as ``open()`` would (``dmservo_fmu_common.
  atomic.new_partial``); ``mkstemp``'s 0600 and a fixed 0644 afterwards ignored both.  A file
  that is **replaced** keeps its permission bits.
* **A symbolic link is followed**: its target is replaced, the link stays.
* **Character devices and FIFOs** (``/dev/null``, ``/dev/stdout``, a named pipe) are **written
  through, never replaced**: the rows are collected in a temporary file in the temporary
  folder and copied into the device only when the writer commits (so a failed run writes
  nothing there either).  ``os.replace`` onto ``/dev/null`` would have swapped the system's
  device for a CSV file (as root).
* **Any other non-regular destination** (a folder, a socket, a block device) and an empty name
  are refused before anything runs, with a one-line ``ValueError``.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import IO, Iterator

from dmservo_fmu_common.atomic import new_partial, put_in_place

_KINDS = {stat.S_IFDIR: "folder", stat.S_IFSOCK: "socket", stat.S_IFBLK: "block device"}


class AtomicOutput:
    """The destination ``path`` of one file, checked now; :meth:`open` the temporary file,
    write, then :meth:`commit` (or :meth:`discard`, also safe after a commit)."""

    def __init__(self, path: Path | str, what: str = "output file") -> None:
        if not isinstance(path, (str, os.PathLike)) or not os.fspath(path).strip():
            raise ValueError(f"{what} {path!r}: expected a file name")
        self.path = Path(path)
        # the file a link leads to (a dangling link: where it points); a device is opened by its
        # own name at commit (/dev/stdout is a link into /proc whose target is no path)
        self.target = Path(os.path.realpath(self.path))
        self.through = False  # a character device or FIFO: written through at commit
        self.mode: int | None = None  # the permission bits of a file that is replaced
        try:
            st = os.stat(self.path)
        except (FileNotFoundError, NotADirectoryError):
            st = None
        if st is not None:
            if stat.S_ISREG(st.st_mode):
                self.mode = stat.S_IMODE(st.st_mode)
            elif stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode):
                self.through = True
                self.target = self.path
            else:
                kind = _KINDS.get(stat.S_IFMT(st.st_mode), "special file")
                raise ValueError(f"{what} {os.fspath(path)}: is a {kind}, expected a regular file "
                                 "(or a character device or FIFO, written through)")
        if not self.through:  # the temporary file goes beside the target: its folder must take it
            folder = self.target.parent
            while not folder.exists() and folder != folder.parent:
                folder = folder.parent
            if not folder.is_dir():
                raise ValueError(f"{what} {os.fspath(path)}: {folder} is not a folder")
            if not os.access(folder, os.W_OK | os.X_OK):
                raise ValueError(f"{what} {os.fspath(path)}: the folder {folder} is not writable")
        self._partial: Path | None = None

    def open(self, mode: str = "wb", **kwargs) -> IO:
        """A new temporary file (``os.fdopen(fd, mode, **kwargs)``) that :meth:`commit` puts in place."""
        if self.through:
            fd, name = tempfile.mkstemp(prefix="dmservo_", suffix=".partial")
            self._partial = Path(name)
        else:
            fd, self._partial = new_partial(self.target)
        try:
            return os.fdopen(fd, mode, **kwargs)
        except BaseException:
            os.close(fd)
            self.discard()
            raise

    def commit(self) -> Path:
        """Put the closed temporary file in place (or copy it into the device)."""
        partial = self._partial
        if partial is None:
            raise RuntimeError(f"{self.path}: nothing to commit")
        try:
            if self.through:
                # no O_CREAT, no O_TRUNC: a device is written to, never created or truncated
                fd = os.open(self.target, os.O_WRONLY)
                with open(fd, "wb") as out:
                    kind = os.fstat(out.fileno()).st_mode
                    if not (stat.S_ISCHR(kind) or stat.S_ISFIFO(kind)):
                        raise ValueError(f"output file {self.path}: is no longer a device or FIFO")
                    with open(partial, "rb") as src:
                        shutil.copyfileobj(src, out, 1 << 20)
                partial.unlink()
            else:
                put_in_place(partial, self.target, mode=self.mode)
            self._partial = None
        finally:
            self.discard()
        return self.path

    def discard(self) -> None:
        """Remove the temporary file, if any (a failed or interrupted write)."""
        if self._partial is not None:
            self._partial.unlink(missing_ok=True)
            self._partial = None


@contextlib.contextmanager
def atomic_output(path: Path | str, what: str = "output file", mode: str = "wb", **kwargs) -> Iterator[IO]:
    """``with atomic_output(path) as f:`` write ``f`` (:meth:`AtomicOutput.open` with ``mode``
    and ``kwargs``); committed when the block ends normally, discarded when it raises."""
    out = AtomicOutput(path, what)
    try:
        with out.open(mode, **kwargs) as f:
            yield f
        out.commit()
    except BaseException:
        out.discard()
        raise


def write_atomic(path: Path | str, data: bytes | str, what: str = "output file") -> Path:
    """Write ``data`` to ``path`` through :class:`AtomicOutput`: the previous file, or none, until
    the new one is complete; never a partial one, also when interrupted."""
    with atomic_output(path, what) as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)
