"""The result store of a study: part files while it runs, one Parquet table at the end, the
record that lets a rerun resume only its own study, and one writer per output file (a lock)."""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
from pathlib import Path
from typing import Any, Sequence

from dmservo.fileio import atomic_output, write_atomic
from dmservo.studies.sweep.spec import StudySpec, parameter_kinds
from fmus.common.atomic import PARTIAL_SUFFIX, replacing

FORMAT = "dmservo-sweep/1"
META_KEY = b"dmservo.studies.sweep"
LOG = logging.getLogger(__name__)


class StudyMismatchError(ValueError):
    """The output file holds the results of another study."""


class StudyBusyError(RuntimeError):
    """Another process is writing the same output file."""


def _arrow_type(kind: str):
    import pyarrow as pa

    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(), "string": pa.string()}[kind]


def table_schema(spec: StudySpec, metrics: Sequence[str]):
    """Columns: system, sample_id, the parameters, status, reason, max_abs_e, the metrics, elapsed_s."""
    import pyarrow as pa

    fields = [pa.field("system", pa.string()), pa.field("sample_id", pa.int64())]
    fields += [pa.field(name, _arrow_type(kind)) for name, kind in parameter_kinds(spec).items()]
    fields += [pa.field("status", pa.string()), pa.field("reason", pa.string()), pa.field("max_abs_e", pa.float64())]
    fields += [pa.field(m, pa.float64()) for m in metrics]
    fields += [pa.field("elapsed_s", pa.float64())]
    return pa.schema(fields)


#: the fields of a study's record and their JSON types (``meta.json``, each part's and the table's metadata)
RECORD_FIELDS = {"format": str, "identity": dict, "samples": int, "ssp_sha256": dict, "columns": list}


def record_problem(stored: Any) -> str | None:
    """Why ``stored`` is not a study's record as :func:`run_study` writes it, or None."""
    if not isinstance(stored, dict):
        return f"a JSON {type(stored).__name__}, not an object"
    for key, kind in RECORD_FIELDS.items():
        value = stored.get(key)
        if key not in stored:
            return f"it has no {key!r}"
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"{key} is {json.dumps(value)[:60]}, expected a JSON {kind.__name__.replace('dict', 'object')}"
    if stored["samples"] < 0:
        return f"samples is {stored['samples']}, expected a count >= 0"
    bad = [k for k, v in stored["ssp_sha256"].items() if not isinstance(v, str)]
    if bad:
        return f"ssp_sha256 of {bad[0]} is {json.dumps(stored['ssp_sha256'][bad[0]])[:60]}, expected a SHA-256 (a string)"
    return None


class ResultStore:
    """The output file ``path`` (Parquet) and, while a study runs, its part files beside it."""

    def __init__(self, path: Path | str, schema, meta: dict[str, Any]):
        self.path = Path(path)
        self.parts = self.path.with_name(self.path.name + ".parts")
        self.schema = schema
        self.meta = meta
        self._seq = 0
        self._lock: tuple[int, Path] | None = None

    # -- one writer at a time ------------------------------------------------------------------
    def lock(self) -> None:
        """Take the output's lock (``.<name>.lock`` beside it; the kernel drops it when the process
        dies, so a killed study leaves no stale lock).

        :meth:`unlock` removes the lock file while it still holds the lock.  A process that opened
        the file just before may then lock the removed file, while a third one creates and locks a
        new one: two holders.  So after locking, the lock counts only if the file locked is still
        the one at the path (same device and inode); otherwise it is taken again on the new file."""
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        lock_path = self.path.with_name(f".{self.path.name}.lock")
        while True:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise StudyBusyError(f"{self.path} is being written by another dmservo sweep (lock {lock_path}); "
                                     "wait for it to end, or use another --output-file") from None
            mine = os.fstat(fd)
            try:
                now = os.stat(lock_path, follow_symlinks=False)
            except FileNotFoundError:
                now = None
            if now is not None and (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino):
                break
            os.close(fd)  # we locked a file its holder has just removed: try the path's file again
        self._lock = (fd, lock_path)

    def unlock(self) -> None:
        if self._lock is not None:
            fd, lock_path = self._lock
            self._lock = None
            lock_path.unlink(missing_ok=True)  # while holding the lock: see lock()
            os.close(fd)

    # -- reading -----------------------------------------------------------------------------------
    def _stored_meta(self) -> tuple[dict | None, str]:
        """The record of the study that wrote what is there, and where it was read: ``meta.json``
        of the parts, else the output file's metadata, else the parts' own (each part carries it,
        so a deleted ``meta.json`` does not skip the check)."""
        import pyarrow.parquet as pq

        meta_file = self.parts / "meta.json"
        if meta_file.is_file():
            try:
                stored = json.loads(meta_file.read_bytes())
                why = record_problem(stored)
                if why:
                    raise ValueError(why)
            except (ValueError, UnicodeDecodeError) as exc:
                raise StudyMismatchError(
                    f"{meta_file}: not a valid record of the study that wrote the part files beside it ({exc}); "
                    "delete it to check against the part files' own record, or use another --output-file") from None
            return stored, str(meta_file)
        if self.path.exists():
            try:
                md = pq.read_schema(self.path).metadata or {}
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
                raise StudyMismatchError(f"{self.path} exists and is not a Parquet file ({exc}); "
                                         "choose another --output-file") from None
            if META_KEY not in md:
                raise StudyMismatchError(f"{self.path} exists and is not a dmservo sweep table; "
                                         "choose another --output-file")
            return self._record(md[META_KEY], self.path), str(self.path)
        records = {}
        for f in self._part_files():
            try:
                md = pq.read_schema(f).metadata or {}
            except Exception:  # noqa: BLE001 - a corrupt part: set aside by done()
                continue
            if META_KEY in md:
                records.setdefault(md[META_KEY], f)
        if len(records) > 1:
            raise StudyMismatchError(f"{self.parts}: the part files were written by different studies "
                                     f"({', '.join(p.name for p in records.values())}); not resumed: "
                                     "delete the folder to start again, or use another --output-file")
        if records:
            (raw, f), = records.items()
            return self._record(raw, f), str(f)
        if self._part_files():
            raise StudyMismatchError(f"{self.parts} holds part files but no {meta_file.name}: cannot check that they "
                                     "belong to this study; not resumed: restore the file, delete the folder to start "
                                     "again, or use another --output-file")
        return None, ""

    @staticmethod
    def _record(raw: bytes, where: Path) -> dict:
        """The study's record kept in the metadata of the Parquet file ``where``, checked."""
        try:
            stored = json.loads(raw)
            why = record_problem(stored)
        except (ValueError, UnicodeDecodeError) as exc:
            why = f"not JSON: {exc}"
        if why:
            raise StudyMismatchError(f"{where}: its record of the study that wrote it is not valid ({why}); "
                                     "not resumed: use another --output-file")
        return stored

    def check(self) -> None:
        """Refuse to resume another study's file, naming what differs."""
        stored, where = self._stored_meta()
        if stored is None:
            return
        if stored.get("format") != FORMAT:
            raise StudyMismatchError(f"{where}: format {stored.get('format')!r}, this dmservo writes {FORMAT!r}")
        diffs = []
        a, b = stored.get("identity", {}), self.meta["identity"]
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                diffs.append(f"{key}: {json.dumps(a.get(key))} there, {json.dumps(b.get(key))} here")
        da, db = stored.get("ssp_sha256", {}), self.meta["ssp_sha256"]
        for name in sorted(set(da) & set(db)):
            if da[name] != db[name]:
                diffs.append(f"the SSP of {name} differs (sha256 {da[name][:12]} there, {db[name][:12]} here: "
                             "rebuilt from other sources?)")
        if not diffs and stored.get("columns") != self.meta["columns"]:
            diffs.append("the table's columns differ (another version of the metrics?)")
        if diffs:
            raise StudyMismatchError(f"{self.path} holds the results of another study, not resumed:\n  "
                                     + "\n  ".join(diffs)
                                     + "\nrerun with the same options, another --output-file, or delete the file")
        if stored.get("samples", 0) > self.meta["samples"]:
            raise StudyMismatchError(f"{self.path} holds {stored['samples']} samples, this study asks for "
                                     f"{self.meta['samples']}: ask for at least {stored['samples']} (a study can be "
                                     "extended, not shrunk) or use another --output-file")

    def _part_files(self) -> list[Path]:
        return sorted(self.parts.glob("part-*.parquet")) if self.parts.is_dir() else []

    def done(self) -> set[tuple[str, int]]:
        """(system, sample_id) of every row already stored (output file and part files).  A part
        file that cannot be read whole is set aside (:meth:`set_aside`): its runs are run again."""
        import pyarrow.parquet as pq

        keys: set[tuple[str, int]] = set()
        if self.path.exists():
            t = pq.read_table(self.path, columns=["system", "sample_id"])
            keys.update(zip(t.column("system").to_pylist(), t.column("sample_id").to_pylist()))
        for f in self._part_files():
            try:
                t = pq.read_table(f).cast(self.schema)
            except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a bad file
                self.set_aside(f, exc)
                continue
            keys.update(zip(t.column("system").to_pylist(), t.column("sample_id").to_pylist()))
        return keys

    def set_aside(self, part: Path, why: BaseException) -> Path:
        """Move an unreadable part file out of the way (``<output>.parts-corrupt/``), say so."""
        aside = self.path.with_name(self.path.name + ".parts-corrupt")
        aside.mkdir(exist_ok=True)
        dest = aside / part.name
        n = 1
        while dest.exists():
            n += 1
            dest = aside / f"{part.stem}.{n}{part.suffix}"
        part.rename(dest)  # a whole file moved to a name that is free, not a write: nothing can be half
        LOG.warning("%s cannot be read (%s: %s): set aside as %s; its runs are run again",
                    part, type(why).__name__, str(why)[:200], dest)
        return dest

    # -- writing -----------------------------------------------------------------------------------
    def start(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)
        for stale in self.parts.glob(f".*{PARTIAL_SUFFIX}"):  # part files whose writing was cut short
            stale.unlink(missing_ok=True)
        write_atomic(self.parts / "meta.json", json.dumps(self.meta, indent=1), "the study's record")
        existing = [int(p.stem.split("-")[1]) for p in self._part_files()]
        self._seq = max(existing, default=0)

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Write ``rows`` (flat dicts, one per run) as one more part file, atomically."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            return
        # each part carries the study's record, so that the check on resuming survives a lost meta.json
        table = pa.Table.from_pylist(list(rows), schema=self.schema).replace_schema_metadata(
            {META_KEY: json.dumps(self.meta).encode()})
        self._seq += 1
        final = self.parts / f"part-{self._seq:06d}.parquet"
        # The bare primitive, not AtomicOutput: a part is the store's own file in its own folder, under
        # its lock, with a fresh name (no device, link or permission bits to respect); and it must be
        # on disk before it has its name (fsync), so that a crash leaves no empty part.
        with replacing(final, fsync=True) as partial:
            pq.write_table(table, partial)

    def consolidate(self, system_order: Sequence[str]):
        """Merge the output file and the parts into the output file (one row per key, sorted by
        system then sample id), atomically; remove the parts.  Returns the table."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        tables = [pq.read_table(self.path).cast(self.schema)] if self.path.exists() else []
        for f in self._part_files():
            try:
                tables.append(pq.read_table(f).cast(self.schema))
            except Exception as exc:  # noqa: BLE001 - damaged since done() read it: its runs are left to redo
                self.set_aside(f, exc)
        table = pa.concat_tables(tables) if tables else self.schema.empty_table()
        systems = table.column("system").to_pylist()
        ids = table.column("sample_id").to_pylist()
        rank = {s: i for i, s in enumerate(system_order)}
        first: dict[tuple[str, int], int] = {}
        for i, key in enumerate(zip(systems, ids)):
            first.setdefault(key, i)
        order = sorted(first.items(), key=lambda kv: (rank.get(kv[0][0], len(rank)), kv[0][0], kv[0][1]))
        table = table.take(pa.array([i for _, i in order], type=pa.int64()))
        table = table.replace_schema_metadata({META_KEY: json.dumps(self.meta).encode()})
        with atomic_output(self.path, "sweep table") as f:
            pq.write_table(table, f)
        shutil.rmtree(self.parts, ignore_errors=True)
        return table


def flat_row(result: dict[str, Any], parameters: dict[str, Any]) -> dict[str, Any]:
    """A worker's result plus the sample's parameter values, as one table row."""
    row = {"system": result["system"], "sample_id": result["sample_id"], **parameters,
           "status": result["status"], "reason": result["reason"], "max_abs_e": result.get("max_abs_e", math.nan),
           "elapsed_s": result.get("elapsed_s", math.nan)}
    row.update(result.get("metrics") or {})
    return row

