"""Private folders for what dmservo caches on disk, trusted before anything is loaded from them.

The caches hold code that is run later (compiled models, the master's C loop), so a folder is used
only if no one else could have written into it; the candidates and the rules are in
``fmus/common/README.md``, "The cache folders". Shipped inside the FMUs: standard library only.
"""
from __future__ import annotations

import logging
import os
import stat
import tempfile
from pathlib import Path

LOG = logging.getLogger("fmus.common.cachedir")
#: group and others may not write a cache folder
_FOREIGN_WRITE = stat.S_IWGRP | stat.S_IWOTH


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def system_tempdir() -> Path:
    """The system's temporary folder as ``tempfile`` finds it ($TMPDIR, $TEMP, $TMP, /tmp, ...),
    whatever a host set ``tempfile.tempdir`` to (a sweep worker points it at its own scratch
    folder: the shared cache must not move with it)."""
    for name in ("TMPDIR", "TEMP", "TMP"):
        d = os.environ.get(name)
        if d and os.path.isdir(d):
            return Path(os.path.realpath(d))
    for d in ("/tmp", "/var/tmp", "/usr/tmp"):
        if os.path.isdir(d):
            return Path(os.path.realpath(d))
    return Path(os.path.realpath(tempfile.gettempdir()))


def shared_temp_root(prefix: str = "dmservo-cache") -> Path:
    """``<tempdir>/<prefix>-<uid>``: the predictable fallback name (its folder is not resolved)."""
    uid = _uid()
    return system_tempdir() / f"{prefix}-{uid if uid is not None else 'user'}"


def cache_roots() -> list[tuple[Path, bool]]:
    """Candidate cache roots, first choice first, each with ``follow``: whether links in its own
    name may be resolved (the user's settings) or not (the shared temporary folder)."""
    roots = []
    if os.environ.get("DMSERVO_CACHE_DIR"):
        roots.append((Path(os.path.realpath(os.path.expanduser(os.environ["DMSERVO_CACHE_DIR"]))), True))
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    roots.append((Path(os.path.realpath(os.path.expanduser(str(base)))) / "dmservo", True))
    roots.append((shared_temp_root(), False))
    return roots


def folder_problem(path: Path | str) -> str | None:
    """Why the folder ``path`` itself is not to be trusted as a cache folder, or None
    (the link itself is looked at, not what it points to)."""
    path = Path(path)
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"{path}: {exc.strerror or exc}"
    if stat.S_ISLNK(st.st_mode):
        return f"{path} is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder"
    uid = _uid()
    if uid is not None and st.st_uid != uid:
        return f"{path} is owned by uid {st.st_uid}, not by this user (uid {uid})"
    if st.st_mode & _FOREIGN_WRITE:
        return f"{path} is writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def ancestor_problem(path: Path | str) -> str | None:
    """Why an existing folder ``path`` (and those above it), that a cache folder is created under,
    would let someone else swap the cache folder, or None."""
    uid = _uid()
    real = Path(os.path.realpath(path))
    for p in (real, *real.parents):
        try:
            st = os.stat(p)
        except OSError as exc:
            return f"{p}: {exc.strerror or exc}"
        if uid is not None and st.st_uid not in (uid, 0):
            return f"{p}, above the cache folder, is owned by uid {st.st_uid} (neither this user, uid {uid}, nor root)"
        if st.st_mode & _FOREIGN_WRITE and not st.st_mode & stat.S_ISVTX:
            return (f"{p}, above the cache folder, is writable by group or others without the sticky bit "
                    f"(mode {stat.S_IMODE(st.st_mode):o})")
    return None


class Untrusted(OSError):
    """A folder that exists but is not to be trusted (see :func:`folder_problem`)."""


def private_folder(root: Path | str, *sub: str, follow: bool = True) -> Path:
    """``root/sub...``, created where missing (mode 0700) and checked: every folder from ``root``
    down must pass :func:`folder_problem`, the folders above ``root`` :func:`ancestor_problem`.

    Raises :class:`Untrusted` for a folder refused for trust, OSError when a folder cannot be
    made (not writable, ...).  ``follow``: resolve links in ``root``'s own name first.
    """
    root = Path(os.path.realpath(root)) if follow else Path(os.path.abspath(root))
    missing = []  # folders above root that do not exist yet (a fresh account has no ~/.cache)
    top = root.parent
    while not os.path.lexists(top) and top != top.parent:
        missing.append(top)
        top = top.parent
    why = ancestor_problem(top)
    if why:
        raise Untrusted(why)
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:
            pass
        why = folder_problem(p)
        if why:
            raise Untrusted(why)
    for part in sub:
        if not part or part in (".", "..") or "/" in part or os.sep in part:
            raise ValueError(f"cache sub-folder {part!r}: expected a plain name")
    folder = root
    for p in (root, *(root.joinpath(*sub[:i + 1]) for i in range(len(sub)))):
        folder = p
        try:
            os.mkdir(p, 0o700)  # never follows a link at p: an existing name fails with EEXIST
        except FileExistsError:
            pass
        why = folder_problem(p)  # also after our own mkdir: a race may have put something else there
        if why:
            raise Untrusted(why)
    return folder


def cache_folder(*sub: str, reasons: list[str] | None = None) -> Path | None:
    """The first trusted cache folder ``<root>/sub...`` of :func:`cache_roots` (created if
    missing), or None when no root can be used.  Each refusal is logged (see the module doc) and,
    with ``reasons``, appended to it for the caller's own fallback message."""
    for root, follow in cache_roots():
        try:
            return private_folder(root, *sub, follow=follow)
        except Untrusted as exc:
            LOG.warning("not using the cache folder %s: %s", root, exc)
            why = str(exc)
        except OSError as exc:
            LOG.debug("cannot use the cache folder %s: %s", root, exc)
            why = f"{root}: {exc.strerror or exc}"
        if reasons is not None:
            reasons.append(why)
    return None
