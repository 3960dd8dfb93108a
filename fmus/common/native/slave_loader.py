"""Loads the Python slave of an FMU from its own resources folder, isolated from every other copy.

This source is compiled into the native wrapper (``fmi2_python.c``; ``dmservo/build/native.py`` embeds
it as a C string) and executed once per process as the module ``_dmservo_fmu_loader_<hash>``
(``<hash>``: of this source, so that two wrapper versions never share state).  The wrapper's
``fmi2Instantiate`` calls :func:`load` and gets the slave class.

Why: pythonfmu's binary (and this wrapper before) put ``resources/`` at ``sys.path[0]`` and
imported the slave module by name, so ``sys.modules`` returned whatever was imported first under
that name: a second FMU with the same model name, or with its own copy of ``fmus.plant``,
``fmus.common`` or ``pythonfmu``, silently ran the first one's code; and every run left its
deleted folder at the head of ``sys.path``.

How (see ``fmus/common/README.md``, "Each FMU runs its own code"):

* The FMU's code is imported into a private package ``_dmservo_fmu_<digest>``, ``<digest>`` the
  SHA-256 of every regular file under ``resources/`` (except ``__pycache__``) and of this loader.
  Its ``__path__`` is the resources folder, so ``<private>.DualMotorPlant``,
  ``<private>.fmus.plant.integrator`` ... load with the normal machinery and relative imports
  and ``importlib.import_module(f"{__package__}.x")`` work.
* Absolute imports of the top-level names that ``resources/`` holds (``from
  fmus.plant.integrator import X``, ``import pythonfmu``) are redirected into the private
  package: every private module runs with its own ``__builtins__`` whose ``__import__`` maps
  those names (CPython's import statement calls the ``__import__`` of the frame's builtins).
  Every other import (``math``, ``numpy``) is the host's, as before.
* One finder on ``sys.meta_path`` serves the private prefixes, and only them.  It runs each
  module from its digested source (never from a ``__pycache__`` it did not digest): compiled once
  and kept as bytecode in the user's trusted cache (:class:`_Bytecode`), and looks the files up
  in the most recent resources folder that still exists, so that a deleted first extraction does
  not break a later lazy import; and it runs only bytes that are those digested (the SHA-256 of
  each file is kept): a folder of an earlier instance, deleted by its host and re-created under
  the same name by someone else, serves nothing.  An extension module is checked the same way
  and against its ELF headers (a truncated library would kill the host with SIGBUS).
* The same content (same digest) shares one loaded copy: repeated instantiation, as in sweeps,
  imports nothing again.  Different content never shares.
* Nothing touches ``sys.path``.
"""
import _imp
import builtins
import hashlib
import importlib
import importlib.machinery
import importlib.util
import marshal
import os
import stat
import sys
import threading
import types

PREFIX = "_dmservo_fmu_"
#: the wrapper runs this source as the module _dmservo_fmu_loader_<hash of this source>
LOADER_DIGEST = __name__[len("_dmservo_fmu_loader_"):] if __name__.startswith("_dmservo_fmu_loader_") else "unversioned"
#: resources folders remembered per package (the most recent first): a sweep extracts thousands
_ROOTS_KEPT = 8
_CHUNK = 1 << 20
#: the fmiModelDescription start tag must come within this many bytes of modelDescription.xml
_DESCRIPTION_HEAD = 1 << 20


class FmuIsolationError(ImportError):
    """The FMU's code cannot be loaded apart from other code in this process: it is not run."""


class FmuGuidError(ValueError):
    """fmi2Instantiate was given a GUID that is not the one of this FMU's modelDescription.xml."""


def _walk_problem(path):
    return FmuIsolationError(f"{path} is a symbolic link to a folder: the FMU's code cannot be identified "
                             "(extract the FMU without links)")


def content_digest(resources, digests=None):
    """SHA-256 (hex) of the regular files under ``resources`` (relative names and bytes), except
    ``__pycache__`` folders, and of this loader's version; with ``digests`` (a dict), also the
    SHA-256 of each file by its relative name."""
    h = hashlib.sha256(b"dmservo fmu code\0" + LOADER_DIGEST.encode() + b"\0")
    for folder, dirs, files in os.walk(resources, onerror=_raise):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for d in dirs:
            if os.path.islink(os.path.join(folder, d)):
                raise _walk_problem(os.path.join(folder, d))
        for name in sorted(files):
            path = os.path.join(folder, name)
            try:
                st = os.stat(path)
            except FileNotFoundError:  # a dangling link: nothing the import system could load
                continue
            if not stat.S_ISREG(st.st_mode):
                continue
            rel = os.fsencode(os.path.relpath(path, resources))
            h.update(len(rel).to_bytes(8, "little") + rel + st.st_size.to_bytes(8, "little"))
            one = hashlib.sha256()
            with open(path, "rb") as f:
                n = 0
                while chunk := f.read(_CHUNK):
                    h.update(chunk)
                    one.update(chunk)
                    n += len(chunk)
            if n != st.st_size:
                raise FmuIsolationError(f"{path} changed while it was read")
            if digests is not None:
                digests[os.path.relpath(path, resources)] = one.hexdigest()
    return h.hexdigest()


def elf_problem(data):
    """Why the bytes of a shared library are shorter than its ELF headers say (a truncated file:
    the pages past its end would raise SIGBUS when touched), or None (also for what is no ELF:
    the dynamic loader then says so itself)."""
    import struct

    if data[:4] != b"\x7fELF" or len(data) < 52 or data[4] not in (1, 2) or data[5] not in (1, 2):
        return None
    e = "<" if data[5] == 1 else ">"
    if data[4] == 2:  # 64-bit: e_phoff, e_shoff; e_phentsize, e_phnum, e_shentsize, e_shnum
        if len(data) < 64:
            return f"{len(data)} bytes, shorter than an ELF header"
        phoff, shoff = struct.unpack_from(e + "QQ", data, 32)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 54)
        segment = e + "4xIQ16xQ"  # p_offset, p_filesz of a program header (p_flags skipped)
    else:
        phoff, shoff = struct.unpack_from(e + "II", data, 28)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(e + "HHHH", data, 42)
        segment = e + "4xI8xI"
    need = max(phoff + phnum * phentsize, shoff + shnum * shentsize)
    if need <= len(data):
        for i in range(phnum):
            fields = struct.unpack_from(segment, data, phoff + i * phentsize)
            offset, filesz = fields[-2], fields[-1]
            need = max(need, offset + filesz)
    if need > len(data):
        return f"its ELF headers describe {need} bytes, the file has {len(data)}: it is truncated"
    return None


def _raise(exc):
    raise exc


def model_description_guid(resources):
    """The FMU's GUID: the guid attribute of ``<resources>/../modelDescription.xml`` (only its
    start tag is read) or, where a host extracted only ``resources/`` and ``binaries/`` (fmpy's
    ``simulate_fmu``), the copy ``resources/fmu_guid.txt`` that ``dmservo build`` writes.
    None when neither exists (a pythonfmu FMU made otherwise): then nothing can be checked."""
    from xml.etree.ElementTree import ParseError, XMLPullParser

    path = os.path.join(os.path.dirname(resources), "modelDescription.xml")
    parser = XMLPullParser(events=("start",))
    read = 0
    try:
        with open(path, "rb") as f:
            while read < _DESCRIPTION_HEAD:
                chunk = f.read(min(65536, _DESCRIPTION_HEAD - read))
                if not chunk:
                    break
                read += len(chunk)
                parser.feed(chunk)
                for _, element in parser.read_events():
                    # FMI 2.0 calls it guid, FMI 3.0 instantiationToken (the wrapper of each passes it)
                    guid = element.get("guid", element.get("instantiationToken"))
                    if element.tag != "fmiModelDescription" or guid is None:
                        raise FmuGuidError(f"{path} has no fmiModelDescription element with a guid "
                                           "(FMI 3.0: instantiationToken) attribute")
                    return guid
    except FileNotFoundError:
        copy = os.path.join(resources, "fmu_guid.txt")
        try:
            with open(copy, "rb") as f:
                return f.read(1024).decode("utf-8", "replace").strip()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise FmuGuidError(f"cannot read {copy} to check the GUID: {exc.strerror or exc}") from None
    except OSError as exc:
        raise FmuGuidError(f"cannot read {path} to check the GUID: {exc.strerror or exc}") from None
    except ParseError as exc:
        raise FmuGuidError(f"{path} is not well-formed XML: {exc}") from None
    raise FmuGuidError(f"{path}: no fmiModelDescription element in its first {read} bytes")


def _top_level_names(root):
    """The names an absolute import finds at the top of ``root``: modules, packages, extensions."""
    names = set()
    suffixes = importlib.machinery.EXTENSION_SUFFIXES
    for entry in os.listdir(root):
        path = os.path.join(root, entry)
        if entry.endswith(".py") and os.path.isfile(path):
            name = entry[:-3]
        elif os.path.isfile(os.path.join(path, "__init__.py")):
            name = entry
        else:
            name = next((entry[: -len(s)] for s in suffixes if entry.endswith(s) and os.path.isfile(path)), None)
        if name and name.isidentifier():
            names.add(name)
    return frozenset(names)


class _Package:
    """One FMU's code, loaded once per content digest."""

    def __init__(self, name, digest, root, label, files):
        self.name = name
        self.digest = digest
        self.files = files  # relative name -> SHA-256 of the bytes digested
        self.roots = [root]
        self.label = label
        self.top_level = _top_level_names(root)
        self.builtins = dict(builtins.__dict__)
        self.builtins["__import__"] = self._make_import(builtins.__import__)

    def _make_import(self, host_import):
        prefix, own = self.name + ".", self.top_level

        def __import__(name, globals=None, locals=None, fromlist=(), level=0):
            if level == 0:
                top = name.partition(".")[0]
                if top in own:
                    module = host_import(prefix + name, globals, locals, fromlist, 0)
                    return module if fromlist else sys.modules[prefix + top]
            return host_import(name, globals, locals, fromlist, level)

        return __import__

    def add_root(self, root):
        if root in self.roots:
            self.roots.remove(root)
        self.roots.insert(0, root)
        del self.roots[_ROOTS_KEPT:]

    def relative(self, path):
        """``path`` relative to the resources folder it lies in, or None."""
        for r in self.roots:
            if path.startswith(r + os.sep):
                return path[len(r) + 1:]
        return None

    def root(self):
        """The most recent resources folder that still exists; ImportError when none does (never
        a folder that is gone: its name may be re-created by someone else)."""
        for r in self.roots:
            if os.path.isdir(r):
                return r
        raise ImportError(f"the resources folders of {self.label} are gone ({', '.join(self.roots)}): "
                          "nothing of its code can be imported any more in this process")

    def verified_bytes(self, path):
        """The bytes of ``path`` (a file under one of the resources folders) if they are those
        digested when the FMU was loaded, else the same file's bytes from another live resources
        folder that has them; ImportError when none has."""
        return self.verified_source(path)[0]

    def verified_source(self, path):
        """(:meth:`verified_bytes` of ``path``, their SHA-256 in hex)."""
        rel = self.relative(path)
        expected = self.files.get(rel) if rel is not None else None
        if expected is None:
            raise ImportError(f"{path} is not one of the files of {self.label} digested when it was loaded")
        tried = []
        for root in [path[: -len(rel) - 1]] + [r for r in self.roots if not path.startswith(r + os.sep)]:
            candidate = os.path.join(root, rel)
            try:
                with open(candidate, "rb") as f:
                    data = f.read()
            except OSError:
                continue
            if hashlib.sha256(data).hexdigest() == expected:
                return data, expected
            tried.append(candidate)
        raise ImportError(f"{rel} of {self.label} differs from the file digested when the FMU was loaded "
                          f"({', '.join(tried) or 'no resources folder holds it any more'}): not run")


class _Bytecode:
    """The bytecode of the FMUs' modules, kept in the user's trusted cache so that a process does
    not compile them again: ``<cache>/fmu-bytecode/<magic>-<optimize>/<source SHA-256>``, where
    ``<cache>`` is the folder that the FMU's own ``fmus.common.cachedir`` trusts (owned by
    this user, not writable by others; an FMU without that module compiles every start).

    An entry is ``_MARK``, the interpreter's magic number, the SHA-256 of the source and of the
    marshalled code, then that code; it is run only if it is a regular file of this user that no
    one else can write, every one of these matches, and it unmarshals to a code object.  Anything
    else (truncated, of another source or interpreter, planted) is compiled again from the
    verified source and the entry replaced, written whole or not at all (the FMU's
    ``fmus.common.atomic``); nothing is written when Python is told not to write bytecode
    (``PYTHONDONTWRITEBYTECODE``, ``-B``).  The code's file names are set to the module's own
    path.  The cache's own helper (``fmus/__init__.py``, ``fmus/common/__init__.py`` and ``cachedir.py``, imported
    to find the folder) is compiled from its source every start."""

    _MARK = b"dmservo fmu bytecode\0"
    _LIMIT = 64 << 20

    def __init__(self):
        self._folders = {}  # package name -> cache folder or None
        self._resolving = set()
        self._pending = []  # entries to write once the package's atomic module can be imported

    def folder(self, package):
        """The cache folder for ``package``'s modules, or None (none trusted, or being found: the
        cache's own helper module, imported to find it, is compiled from its source)."""
        if package.name in self._folders:
            return self._folders[package.name]
        if package.name in self._resolving or "fmus" not in package.top_level:
            return None
        self._resolving.add(package.name)
        folder = None
        try:
            cachedir = importlib.import_module(f"{package.name}.fmus.common.cachedir")
            tag = f"{importlib.util.MAGIC_NUMBER.hex()}-{sys.flags.optimize}"
            folder = cachedir.cache_folder("fmu-bytecode", tag)
        except Exception:  # noqa: BLE001 - without a cache the modules are compiled, as before
            folder = None
        finally:
            self._resolving.discard(package.name)
        self._folders[package.name] = folder
        return folder

    def code(self, package, source, digest, path):
        """The code of ``source`` (bytes whose SHA-256 is ``digest``, hex), for the file ``path``."""
        folder = self.folder(package)
        entry = os.path.join(str(folder), digest) if folder is not None else None
        code = self._read(entry, digest) if entry is not None else None
        if code is None:
            code = compile(source, path, "exec", dont_inherit=True)
            if entry is not None and not sys.dont_write_bytecode:
                self._pending.append((package, entry, digest, code))
                self.flush()
        else:
            _imp._fix_co_filename(code, path)
        return code

    def _header(self, digest, payload):
        return self._MARK + importlib.util.MAGIC_NUMBER + bytes.fromhex(digest) + hashlib.sha256(payload).digest()

    def _read(self, entry, digest):
        try:
            fd = os.open(entry, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
        except OSError:
            return None
        try:
            st = os.fstat(fd)
            uid = os.getuid() if hasattr(os, "getuid") else None
            if (not stat.S_ISREG(st.st_mode) or (uid is not None and st.st_uid != uid)
                    or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) or st.st_size > self._LIMIT):
                return None
            with os.fdopen(fd, "rb", closefd=False) as f:
                data = f.read(self._LIMIT + 1)
        except OSError:
            return None
        finally:
            os.close(fd)
        size = len(self._MARK) + 4 + 32 + 32
        payload = data[size:]
        if len(data) <= size or data[:size] != self._header(digest, payload):
            return None
        try:
            code = marshal.loads(payload)
        except (ValueError, EOFError, TypeError):
            return None
        return code if isinstance(code, types.CodeType) else None

    def flush(self, importing=False):
        """Write the entries compiled so far whose package's ``fmus.common.atomic`` is
        imported (``importing``: import it first; not while it is being imported itself)."""
        kept = []
        for package, entry, digest, code in self._pending:
            name = f"{package.name}.fmus.common.atomic"
            replace_bytes = getattr(sys.modules.get(name), "replace_bytes", None)
            if replace_bytes is None and importing:
                try:
                    replace_bytes = importlib.import_module(name).replace_bytes
                except Exception:  # noqa: BLE001 - without it nothing is written: compiled next time too
                    continue
            if replace_bytes is None:
                kept.append((package, entry, digest, code))
                continue
            try:
                payload = marshal.dumps(code)
                replace_bytes(entry, self._header(digest, payload) + payload)
            except Exception:  # noqa: BLE001 - a cache that cannot be written: compiled next time too
                pass
        self._pending = kept


_BYTECODE = _Bytecode()


class _SourceLoader(importlib.machinery.SourceFileLoader):
    """Runs a private module with its package's builtins, from the source itself (its bytecode
    kept in the trusted cache by :class:`_Bytecode`)."""

    def __init__(self, fullname, path, package):
        super().__init__(fullname, path)
        self._package = package

    def exec_module(self, module):
        module.__dict__["__builtins__"] = self._package.builtins
        super().exec_module(module)

    def get_code(self, fullname):
        # not SourceLoader.get_code: that one would run a __pycache__/*.pyc whose header merely
        # matches the source's mtime and size (the FMU archives all carry the same 1980 stamp)
        source, digest = self._package.verified_source(self.path)
        return _BYTECODE.code(self._package, source, digest, self.path)

    def set_data(self, path, data, *, _mode=0o666):
        pass  # no bytecode written into the FMU's folder

    def get_source(self, fullname):
        try:
            return super().get_source(fullname)
        except ImportError:
            # tracebacks: the file went with its extraction; a newer one has the same bytes
            rel = self._package.relative(self.path)
            for root in self._package.roots if rel is not None else ():
                path = os.path.join(root, rel)
                if os.path.isfile(path):
                    with open(path, "rb") as f:
                        return importlib.util.decode_source(f.read())
            raise


class _ExtensionLoader(importlib.machinery.ExtensionFileLoader):
    """Loads a private extension module only if its file is the one digested and is as long as its
    ELF headers say."""

    def __init__(self, fullname, path, package):
        super().__init__(fullname, path)
        self._package = package

    def create_module(self, spec):
        data = self._package.verified_bytes(self.path)
        problem = elf_problem(data)
        if problem:
            raise ImportError(f"{self.path}: {problem}: not loaded")
        return super().create_module(spec)


class _Finder:
    """On ``sys.meta_path``: serves the names under the private prefixes, and only them."""

    def __init__(self):
        self.packages = {}

    def find_spec(self, fullname, path=None, target=None):
        top, _, rest = fullname.partition(".")
        package = self.packages.get(top)
        if package is None:
            return None
        root = package.root()
        if not rest:  # the package itself is made by load(); this serves a reload or a re-import
            spec = importlib.machinery.ModuleSpec(top, None, is_package=True)
            spec.submodule_search_locations = [root]
            return spec
        base = os.path.join(root, *rest.split("."))
        init = os.path.join(base, "__init__.py")
        if os.path.isfile(init):
            return importlib.util.spec_from_file_location(
                fullname, init, loader=_SourceLoader(fullname, init, package), submodule_search_locations=[base])
        if os.path.isfile(base + ".py"):
            return importlib.util.spec_from_file_location(
                fullname, base + ".py", loader=_SourceLoader(fullname, base + ".py", package))
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            if os.path.isfile(base + suffix):
                return importlib.util.spec_from_file_location(
                    fullname, base + suffix, loader=_ExtensionLoader(fullname, base + suffix, package))
        if os.path.isdir(base):  # a folder without __init__.py: a namespace package, as on sys.path
            spec = importlib.machinery.ModuleSpec(fullname, None, is_package=True)
            spec.submodule_search_locations = [base]
            return spec
        # No other finder may serve a private name (the standard one would, from the parent's
        # __path__, without the private builtins).
        raise ModuleNotFoundError(f"No module named {rest!r} in the resources of {package.label} ({root})",
                                  name=fullname)

    def invalidate_caches(self):
        pass


_FINDER = _Finder()
_LOCK = threading.RLock()


def _ensure_finder():
    """The finder first on sys.meta_path: a hook placed before it could claim a private name
    (from the parent's __path__) and run it without the private imports."""
    meta_path = sys.meta_path
    if not meta_path or meta_path[0] is not _FINDER:
        if _FINDER in meta_path:
            meta_path.remove(_FINDER)
        meta_path.insert(0, _FINDER)


def _package_for(resources, label):
    files = {}
    digest = content_digest(resources, files)
    name = PREFIX + digest[:16]
    package = _FINDER.packages.get(name)
    if package is not None:
        if package.digest != digest:  # 64-bit prefix collision: never share, never guess
            raise FmuIsolationError(
                f"{label} and {package.label} ({package.roots[0]}) have different code under the same private "
                f"name {name}: the second FMU cannot be isolated in this process")
        package.add_root(resources)
        module = sys.modules.get(name)
        if isinstance(getattr(module, "__path__", None), list):  # for pkgutil, importlib.resources
            module.__path__[:] = [package.root()]
        return package
    existing = sys.modules.get(name)
    if existing is not None:
        raise FmuIsolationError(f"{label}: the private module name {name} is taken in sys.modules by "
                                f"{getattr(existing, '__file__', None) or existing!r}")
    package = _Package(name, digest, resources, label, files)
    module = type(sys)(name, f"the Python code of {label}")
    module.__path__ = [resources]
    module.__package__ = name
    module.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
    module.__spec__.submodule_search_locations = module.__path__
    module.__file__ = None
    sys.modules[name] = module
    _FINDER.packages[name] = package
    return package


def load(resources, module_name, guid, label=None):
    """The slave class ``<module_name>.<module_name>`` of the FMU whose resources folder is
    ``resources``, from the FMU's own code; ``guid`` must be the FMU's (fmuGUID)."""
    resources = os.path.abspath(resources)
    label = label or f"{module_name} ({resources})"
    expected = model_description_guid(resources)
    if expected is not None and guid != expected:
        raise FmuGuidError(f"fmuGUID {guid!r} is not the GUID of this FMU ({expected!r}): the importer must pass "
                           "the guid of the FMU's modelDescription.xml")
    if not module_name.isidentifier():
        raise FmuIsolationError(f"slavemodule.txt names {module_name!r}, which is not a Python module name")
    if module_name not in _top_level_names(resources):
        raise ModuleNotFoundError(f"No module named {module_name!r}: the resources hold no {module_name}.py",
                                  name=module_name)
    with _LOCK:
        package = _package_for(resources, label)
        _ensure_finder()
        module = importlib.import_module(f"{package.name}.{module_name}")
        _BYTECODE.flush(importing=True)
    return getattr(module, module_name)
