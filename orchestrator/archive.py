"""Safe extraction of SSP and FMU archives (both are zip files).

Refused, with a message naming every offending entry: absolute paths (``/x``, ``C:x``), any
``..`` component, backslashes (a Windows path that would mean something else here), symbolic
links and other special files.  Sizes are bounded (total uncompressed bytes and entry count,
checked on the declared sizes and again while the bytes are copied, so a lying header cannot
get past).  A truncated archive is said to be one (not taken for the directory of an FMU inside
it).  XML descriptions are read whole, so they are bounded apart (:data:`MAX_XML_BYTES`) and read
with a bounded reader (:func:`read_member`, :func:`read_bounded`).  :func:`check_archive` is
every check before extraction, without extracting (for ``dmservo validate``).  Temporary folders
are removed when the ``with`` block ends, also on failure.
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
#: the largest XML description read whole (an FMU's modelDescription.xml, a SystemStructure.ssd, an
#: .ssv): the project's are < 20 KB, those of large Modelica models a few MB.  lxml needs several
#: times the file's size, so without a bound a 784 KB SSP padded to 600 MB took 1.2 GB to read.
MAX_XML_BYTES = 64 << 20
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


def open_zip(archive: Path | str) -> zipfile.ZipFile:
    """``archive`` opened as a zip file; ArchiveError if it is none, or a truncated or corrupt one.

    A truncated SSP can still look like a zip: its last 64 KB may hold the directory of an FMU
    stored inside it, which zipfile then takes for the archive's own (with the FMU's entries at
    an offset).  An SSP or FMU has nothing before its first entry, so a directory that does not
    start at byte 0 is refused as truncated or corrupt."""
    archive = Path(archive)
    if not archive.is_file():
        raise ArchiveError(f"{archive}: no such file")
    if not zipfile.is_zipfile(archive):
        raise ArchiveError(f"{archive}: not a zip archive, or a truncated one (no zip directory at its end)")
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ArchiveError(f"{archive}: truncated or corrupt zip archive: {exc}") from None
    infos = zf.infolist()
    first = min((info.header_offset for info in infos), default=0)
    if first != 0:
        zf.close()
        raise ArchiveError(f"{archive}: truncated or corrupt zip archive: its directory describes only the data "
                           f"from byte {first} on (the directory of an archive stored inside it)")
    return zf


def _checked_entries(zf: zipfile.ZipFile, archive: Path, max_bytes: int, max_entries: int) -> list[zipfile.ZipInfo]:
    infos = zf.infolist()
    if len(infos) > max_entries:
        raise ArchiveError(f"{archive}: {len(infos)} entries, more than the allowed {max_entries}")
    bad = [f"{info.filename!r} {why}" for info in infos if (why := entry_problem(info))]
    if bad:
        raise ArchiveError(f"{archive}: refused entr{'ies' if len(bad) > 1 else 'y'}: " + "; ".join(bad))
    twice = duplicate_names(infos)
    if twice:
        raise ArchiveError(_duplicates_message(archive, twice))
    declared = sum(info.file_size for info in infos)
    if declared > max_bytes:
        raise ArchiveError(f"{archive}: {declared} bytes uncompressed, more than the allowed {max_bytes}")
    for info in infos:
        if is_description(info.filename) and info.file_size > MAX_XML_BYTES:
            raise ArchiveError(_too_large(f"{archive}: {info.filename}", info.file_size))
    return infos


def duplicate_names(infos: list[zipfile.ZipInfo]) -> list[str]:
    """The entry names that occur more than once (folders' trailing slashes aside)."""
    seen, twice = set(), []
    for info in infos:
        name = info.filename.rstrip("/")
        if name in seen and name not in twice:
            twice.append(name)
        seen.add(name)
    return twice


def _duplicates_message(archive: Path, twice: list[str]) -> str:
    # tools disagree on which copy counts (Python's zipfile reads the last, others the first): the
    # description checked and the one run could differ
    return (f"{archive}: the entr{'ies' if len(twice) > 1 else 'y'} {', '.join(map(repr, twice[:10]))} "
            f"occur{'' if len(twice) > 1 else 's'} more than once; an archive with two entries of one name is "
            "ambiguous (tools read different copies): rebuild it")


def check_archive(archive: Path | str, *, max_bytes: int = MAX_BYTES, max_entries: int = MAX_ENTRIES) -> None:
    """Raise :class:`ArchiveError` for anything :func:`safe_extract` would refuse before writing
    (not a zip, truncated, unsafe entries, sizes), without extracting: what ``dmservo validate``
    and the checks before a run share with the extraction itself."""
    archive = Path(archive)
    with open_zip(archive) as zf:
        _checked_entries(zf, archive, max_bytes, max_entries)


def is_description(name: str) -> bool:
    """An entry the master parses whole: an FMU's modelDescription.xml, an SSP's .ssd/.ssv/.ssm."""
    return name == "modelDescription.xml" or name.lower().endswith((".ssd", ".ssv", ".ssm"))


def _too_large(what: str, size: int, limit: int | None = None) -> str:
    return (f"{what} is {size} bytes, more than the {MAX_XML_BYTES if limit is None else limit} allowed "
            f"for an XML description read whole")


def read_bounded(path: Path | str, what: str | None = None, limit: int | None = None) -> bytes:
    """The bytes of the file ``path``, ArchiveError if it holds more than ``limit`` (default
    :data:`MAX_XML_BYTES`); never reads more than ``limit + 1`` bytes, whatever ``stat`` said."""
    limit = MAX_XML_BYTES if limit is None else limit
    what = what or str(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ArchiveError(_too_large(what, max(size, len(data)), limit))
    return data


def read_member(archive: Path | str, name: str, limit: int | None = None) -> bytes:
    """The bytes of entry ``name`` of the zip ``archive``, bounded as :func:`read_bounded`:
    refused on the declared size before anything is decompressed, and zipfile stops at the
    declared size (a lying header ends in a CRC error, not in more bytes)."""
    limit = MAX_XML_BYTES if limit is None else limit
    archive = Path(archive)
    with open_zip(archive) as zf:
        try:
            info = zf.getinfo(name)
        except KeyError:
            raise ArchiveError(f"{archive}: has no {name}") from None
        if sum(1 for i in zf.infolist() if i.filename == name) > 1:
            raise ArchiveError(_duplicates_message(archive, [name]))
        if info.file_size > limit:
            raise ArchiveError(_too_large(f"{archive.name}: {name}", info.file_size, limit))
        try:
            with zf.open(info) as f:
                data = f.read(limit + 1)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError, OSError) as exc:
            raise ArchiveError(f"{archive}: entry {name!r} cannot be read: {exc}") from None
    if len(data) > limit:
        raise ArchiveError(_too_large(f"{archive.name}: {name}", len(data), limit))
    return data


def safe_extract(archive: Path | str, dest: Path | str, *, max_bytes: int = MAX_BYTES,
                 max_entries: int = MAX_ENTRIES) -> list[str]:
    """Extract ``archive`` into the folder ``dest`` (created) and return the file names.

    Raises :class:`ArchiveError` before writing anything if an entry is unsafe or the declared
    sizes exceed the bounds (:func:`check_archive`), and while writing if the actual bytes do.
    """
    archive, dest = Path(archive), Path(dest)
    with open_zip(archive) as zf:
        infos = _checked_entries(zf, archive, max_bytes, max_entries)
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
