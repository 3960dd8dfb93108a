"""Writing result files: whole or not at all, with the user's umask, never over a device.

Every file the project writes for a user (the master's CSV, the packed SSPs, the built FMUs, the
paper's report) goes through :class:`AtomicOutput`: the bytes go to a temporary file beside the
destination, renamed into place only when the writer commits, so a reader (or a failed run)
never sees half a file and a failed run leaves the previous file untouched.  The temporary file
and the rename are ``fmus.common.atomic``'s (shared with the files written inside the
FMUs); what this module adds are the checks a user's destination needs.

Decisions (what a user's destination may be):

* **New files get the umask**: the temporary file is created with mode 0666 and the kernel
  applies the umask (and a folder's default ACL), as ``open()`` would (``fmus.common.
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
* **An output that is one of the run's inputs** (the same file, through links and hard links:
  compared by device and inode; any file of an input folder) is refused before anything runs
  (:func:`inputs_problem`): ``--output-file v.ssp`` would have replaced the system by its result.
* **A failed write names the file it was for** (:class:`WriteError`: ``cannot write output file
  r.csv: No space left on device``), never the temporary file beside it.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import IO, Iterator

from fmus.common.atomic import new_partial, put_in_place

_KINDS = {stat.S_IFDIR: "folder", stat.S_IFSOCK: "socket", stat.S_IFBLK: "block device"}
#: the files of an input folder compared with an output, at most (an SSP folder has a few)
_FOLDER_FILES = 10_000


class WriteError(OSError):
    """A file could not be written; the message names it (not its temporary file) and why."""

    def __str__(self) -> str:
        return self.args[1] if len(self.args) > 1 else super().__str__()


def write_error(exc: OSError, path: Path | str, what: str = "output file") -> WriteError:
    """``exc`` (raised while writing ``path`` or its temporary file) as a :class:`WriteError`."""
    if isinstance(exc, WriteError):
        return exc
    return WriteError(exc.errno, f"cannot write {what} {os.fspath(path)}: {exc.strerror or exc}")


def _identities(path: Path) -> dict[tuple[int, int], Path]:
    """(device, inode) of the file ``path`` or of the files under the folder ``path``."""
    try:
        st = os.stat(path)
    except OSError:
        return {}
    if not stat.S_ISDIR(st.st_mode):
        return {(st.st_dev, st.st_ino): path}
    found = {}
    for folder, _, files in os.walk(path):
        for name in files:
            f = Path(folder, name)
            try:
                s = os.stat(f)
            except OSError:
                continue
            found[(s.st_dev, s.st_ino)] = f
            if len(found) >= _FOLDER_FILES:
                return found
    return found


def inputs_problem(outputs: dict[str, Path | str | None], inputs: dict[str, Path | str | None]) -> str | None:
    """Why writing the ``outputs`` (``{what: path}``, e.g. ``{"--output-file": "r.csv"}``) would
    replace one of the ``inputs`` (``{what: path}``; a folder stands for every file in it) or
    another of the outputs, or None.  Files are compared by device and inode, so links, hard
    links and other spellings of a name are found; an output that does not exist yet is
    compared with the others by its resolved name."""
    seen: dict[tuple[int, int], tuple[str, Path]] = {}
    for what, path in inputs.items():
        if path is not None:
            for key, f in _identities(Path(path)).items():
                seen.setdefault(key, (what, f))
    names: dict[str, str] = {}
    for what, path in outputs.items():
        if path is None:
            continue
        try:
            st = os.stat(path)
            key = (st.st_dev, st.st_ino) if stat.S_ISREG(st.st_mode) else None
        except OSError:
            key = None
        if key is not None and key in seen:
            other, f = seen[key]
            same = f"the same file as {other}" + ("" if os.fspath(f) == os.fspath(path) else f" ({f})")
            return f"{what} {os.fspath(path)} is {same}: it would be replaced; choose another name"
        real = os.path.realpath(path)
        if real in names:
            return f"{what} {os.fspath(path)} is the same file as {names[real]}: choose another name"
        names[real] = what
        if key is not None:
            seen[key] = (what, Path(path))
    return None


class AtomicOutput:
    """The destination ``path`` of one file, checked now; :meth:`open` the temporary file,
    write, then :meth:`commit` (or :meth:`discard`, also safe after a commit)."""

    def __init__(self, path: Path | str, what: str = "output file") -> None:
        if not isinstance(path, (str, os.PathLike)) or not os.fspath(path).strip():
            raise ValueError(f"{what} {path!r}: expected a file name")
        self.path = Path(path)
        self.what = what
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
        try:
            if self.through:
                fd, name = tempfile.mkstemp(prefix="dmservo_", suffix=".partial")
                self._partial = Path(name)
            else:
                fd, self._partial = new_partial(self.target)
        except OSError as exc:
            raise write_error(exc, self.path, self.what) from None
        try:
            return os.fdopen(fd, mode, **kwargs)
        except BaseException:
            os.close(fd)
            self.discard()
            raise

    def commit(self) -> Path:
        """Put the closed temporary file in place (or copy it into the device); a failure is a
        :class:`WriteError` naming the destination."""
        partial = self._partial
        if partial is None:
            raise RuntimeError(f"{self.path}: nothing to commit")
        try:
            self._commit(partial)
        except OSError as exc:
            raise write_error(exc, self.path, self.what) from None
        return self.path

    def _commit(self, partial: Path) -> None:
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
        try:
            with out.open(mode, **kwargs) as f:
                yield f
        except OSError as exc:  # the writes, or closing the file: say which file it was for
            raise write_error(exc, path, what) from None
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
