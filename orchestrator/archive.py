"""Safe extraction of SSP and FMU archives (both are zip files).

Refused, with a message naming every offending entry: absolute paths (``/x``, ``C:x``), any
``..`` component, backslashes (a Windows path that would mean something else here), symbolic
links and other special files.  Sizes are bounded (total uncompressed bytes and entry count,
checked on the declared sizes and again while the bytes are copied, so a lying header cannot
get past).  Temporary folders are removed when the ``with`` block ends, also on failure.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath
from typing import Iterator

from .errors import ArchiveError

#: default bounds of one extraction (an FMU of this project is < 1 MB, an SSP < 5 MB)
MAX_BYTES = 1 << 30
MAX_ENTRIES = 10_000
_CHUNK = 1 << 20
_DRIVE = re.compile(r"^[A-Za-z]:")


def entry_problem(info: zipfile.ZipInfo) -> str | None:
    """Why the entry may not be extracted, or None when it is a plain file or folder."""
    name = info.filename
    if "\\" in name:
        return "contains a backslash"
    if name.startswith("/") or _DRIVE.match(name):
        return "is an absolute path"
    if ".." in PurePosixPath(name).parts:
        return "leaves the extraction folder ('..')"
    mode = (info.external_attr >> 16) & 0xFFFF
    kind = stat.S_IFMT(mode)
    if kind == stat.S_IFLNK:
        return "is a symbolic link"
    if kind not in (0, stat.S_IFREG, stat.S_IFDIR):
        return "is a special file"
    return None


def safe_extract(archive: Path | str, dest: Path | str, *, max_bytes: int = MAX_BYTES,
                 max_entries: int = MAX_ENTRIES) -> list[str]:
    """Extract ``archive`` into the folder ``dest`` (created) and return the file names.

    Raises :class:`ArchiveError` before writing anything if an entry is unsafe or the declared
    sizes exceed the bounds, and while writing if the actual bytes do.
    """
    archive, dest = Path(archive), Path(dest)
    if not archive.is_file():
        raise ArchiveError(f"{archive}: no such file")
    if not zipfile.is_zipfile(archive):
        raise ArchiveError(f"{archive}: not a zip archive")
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ArchiveError(f"{archive}: cannot be read as a zip archive: {exc}") from None
    with zf:
        infos = zf.infolist()
        if len(infos) > max_entries:
            raise ArchiveError(f"{archive}: {len(infos)} entries, more than the allowed {max_entries}")
        bad = [f"{info.filename!r} {why}" for info in infos if (why := entry_problem(info))]
        if bad:
            raise ArchiveError(f"{archive}: refused entr{'ies' if len(bad) > 1 else 'y'}: " + "; ".join(bad))
        declared = sum(info.file_size for info in infos)
        if declared > max_bytes:
            raise ArchiveError(f"{archive}: {declared} bytes uncompressed, more than the allowed {max_bytes}")
        dest.mkdir(parents=True, exist_ok=True)
        root = str(dest.resolve())
        safe_dirs = {root}  # folders known to be real folders inside root (not links out of it)
        written = 0
        names = []
        for info in infos:
            # entry_problem refused "..", absolute paths and backslashes: the joined path stays
            # inside root as a string; links already in dest are checked once per folder below
            # and refused for the file itself by O_NOFOLLOW.
            target = os.path.normpath(os.path.join(root, info.filename))
            if target != root and not target.startswith(root + os.sep):  # belt and braces
                raise ArchiveError(f"{archive}: entry {info.filename!r} leaves the extraction folder")
            folder = target if info.is_dir() else os.path.dirname(target)
            if folder not in safe_dirs:
                os.makedirs(folder, exist_ok=True)
                real = os.path.realpath(folder)
                if real != root and not real.startswith(root + os.sep):
                    raise ArchiveError(f"{archive}: entry {info.filename!r} leaves the extraction folder")
                safe_dirs.add(folder)
            if info.is_dir():
                continue
            size = 0
            try:
                fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
            except OSError as exc:
                raise ArchiveError(f"{archive}: entry {info.filename!r} cannot be written: {exc}") from None
            try:
                with zf.open(info) as src, open(fd, "wb", closefd=False) as out:
                    while chunk := src.read(_CHUNK):
                        size += len(chunk)
                        written += len(chunk)
                        if size > info.file_size or written > max_bytes:
                            raise ArchiveError(
                                f"{archive}: entry {info.filename!r} is larger than its header says "
                                f"or the archive exceeds {max_bytes} bytes"
                            )
                        out.write(chunk)
                os.fchmod(fd, 0o644)
            except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError) as exc:
                raise ArchiveError(f"{archive}: entry {info.filename!r} cannot be extracted: {exc}") from None
            finally:
                os.close(fd)
            names.append(info.filename)
    return names


@contextlib.contextmanager
def temporary_folder(prefix: str) -> Iterator[Path]:
    """A fresh folder, removed with everything in it when the block ends (also on failure)."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def unpacked_ssp(path: Path | str) -> Iterator[Path]:
    """The path of the system's SSD file: ``SystemStructure.ssd`` in a folder, an ``.ssd`` file
    itself, or in a temporary extraction of an ``.ssp`` archive (removed afterwards).  Relative
    sources (FMUs, ``.ssv`` files) resolve against the SSD's folder."""
    path = Path(path)
    if path.is_dir():
        yield path / "SystemStructure.ssd"
    elif path.is_file() and path.suffix.lower() == ".ssd":
        yield path
    elif path.is_file():
        with temporary_folder("dmservo_ssp_") as tmp:
            safe_extract(path, tmp)
            yield tmp / "SystemStructure.ssd"
    else:
        raise ArchiveError(f"{path}: no such file or folder")
