"""The cache folders that hold code (``fmus.common.cachedir``): nothing planted in a shared
temporary folder is loaded, neither a compiled model (loaded from a private copy of verified bytes,
shipped by the build only from a trusted cache) nor the master's compiled loop; what is loaded from a
trusted folder is what was verified.

The attacks run in a fresh interpreter whose only cache candidate is ``<TMPDIR>/dmservo-cache-<uid>``
in a fake shared temporary folder (mode 1777, as ``/tmp``): ``DMSERVO_CACHE_DIR`` unset,
``XDG_CACHE_HOME`` under a regular file (so ``~/.cache`` cannot be made: as root, permissions
alone would not stop it)."""
from __future__ import annotations

import json
import logging
import os
import stat
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import pytest

from fmus.common import cachedir

UID = os.getuid()
#: another user's uid for the planted folders (needs root to chown); without root the planted
#: folders are writable by others instead, which must be refused just the same
NOBODY = 65534
PLANTS = ["writable-by-others"] + (["other-owner"] if UID == 0 else [])


def _shared_tmp(tmp_path: Path) -> Path:
    shared = tmp_path / "shared-tmp"
    shared.mkdir()
    shared.chmod(0o1777)
    return shared


def _env(tmp_path: Path, shared: Path, **extra) -> dict[str, str]:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    env = {k: v for k, v in os.environ.items() if k not in ("DMSERVO_CACHE_DIR", "DMSERVO_PURE_PYTHON",
                                                              "DMSERVO_MASTER_LOOP")}
    env.update(TMPDIR=str(shared), XDG_CACHE_HOME=str(blocker / "cache"), **extra)
    return env


def _run(code: str, env: dict[str, str]) -> tuple[dict, str]:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stderr


def _plant_tree(top: Path, how: str) -> None:
    """Make every folder and file under ``top`` (and ``top``) another user's."""
    for p in [top, *top.rglob("*")]:
        if how == "other-owner":
            os.lchown(p, NOBODY, NOBODY)
            if p.is_dir():
                p.chmod(0o755)
        elif p.is_dir():
            p.chmod(0o777)


LOAD_KERNEL = """
    import json, logging
    logging.basicConfig(level=logging.WARNING)
    from fmus.common import compiled
    t = compiled.load("fmus.plant.kernel")
    print(json.dumps({"compiled": t.compiled, "problem": t.problem, "file": t.module.__spec__.origin}))
"""


# ----------------------------------------------------------------------------------------------
# The compiled models
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("how", PLANTS)
def test_a_compiled_model_is_loaded_from_a_private_copy_never_from_a_planted_folder(tmp_path, how):
    shared = _shared_tmp(tmp_path)
    planted_root = shared / f"dmservo-cache-{UID}"
    (planted_root / "aot-load").mkdir(parents=True)
    _plant_tree(planted_root, how)
    out, stderr = _run(LOAD_KERNEL, _env(tmp_path, shared))
    assert out["compiled"] and out["problem"] is None
    assert not out["file"].startswith(str(planted_root)) and not Path(out["file"]).exists()  # a copy, removed
    assert f"not using the cache folder {planted_root}" in stderr


@pytest.mark.parametrize("how", PLANTS)
def test_a_compiled_module_planted_in_the_shared_build_cache_is_not_shipped(tmp_path, how):
    """dmservo build takes a module from its cache only from a trusted folder (and checks its record)."""
    from dmservo.build import aot

    module = aot.BY_NAME["fmus.plant.kernel"]
    shared = _shared_tmp(tmp_path)
    planted_root = shared / f"dmservo-cache-{UID}"
    planted = planted_root / "aot" / aot.cache_key(module) / module.file_name
    planted.parent.mkdir(parents=True)
    planted.write_bytes(b"planted")
    planted.with_name(planted.name + ".json").write_text(json.dumps({"sha256": __import__("hashlib").sha256(
        b"planted").hexdigest()}))
    _plant_tree(planted_root, how)
    code = f"""
        import json
        from pathlib import Path
        from dmservo.build import aot
        path = aot.compile_module(aot.BY_NAME["fmus.plant.kernel"], Path({str(tmp_path / "build")!r}))
        print(json.dumps({{"path": str(path), "bytes": len(path.read_bytes())}}))
    """
    out, stderr = _run(code, _env(tmp_path, shared))
    assert out["path"].startswith(str(tmp_path / "build")) and out["bytes"] > 1000
    assert f"not using the cache folder {planted_root}" in stderr


# ----------------------------------------------------------------------------------------------
# The master's compiled loop
# ----------------------------------------------------------------------------------------------
PLANTED_C = r"""
#include <Python.h>
#include <stdio.h>
static struct PyModuleDef def = {PyModuleDef_HEAD_INIT, "_steploop", NULL, -1, NULL};
PyMODINIT_FUNC PyInit__steploop(void) {
    FILE *f = fopen(MARKER, "w");
    if (f) { fputs("planted", f); fclose(f); }
    return PyModule_Create(&def);
}
"""

LOAD_LOOP = """
    import json, logging
    logging.basicConfig(level=logging.WARNING)
    from orchestrator import compiled
    m = compiled.load()
    print(json.dumps({"file": getattr(m, "__file__", None), "real": hasattr(m, "Loop")}))
"""


def _planted_so(folder: Path, marker: Path) -> Path:
    from orchestrator import compiled

    cc = compiled._compiler()
    include = sysconfig.get_paths()["include"]
    if cc is None or not (Path(include) / "Python.h").is_file():
        pytest.skip("needs a C compiler and Python.h")  # the project's requirements; CI has both
    c = folder.parent / "planted.c"
    c.write_text(PLANTED_C.replace("MARKER", json.dumps(str(marker))))
    so = folder / f"_steploop{compiled._suffix()}"
    subprocess.run([*cc, "-shared", "-fPIC", f"-I{include}", str(c), "-o", str(so)], check=True)
    c.unlink()
    return so


def _loop_folder(root: Path) -> Path:
    from orchestrator import compiled

    folder = root / "orchestrator-steploop" / compiled.cache_key(compiled._compiler() or ["cc"])
    folder.mkdir(parents=True)
    return folder


@pytest.mark.parametrize("how", PLANTS)
def test_a_library_planted_in_the_shared_cache_is_not_loaded(tmp_path, how):
    shared = _shared_tmp(tmp_path)
    planted_root = shared / f"dmservo-cache-{UID}"
    marker = tmp_path / "ran-planted-code"
    _planted_so(_loop_folder(planted_root), marker)
    _plant_tree(planted_root, how)
    out, stderr = _run(LOAD_LOOP, _env(tmp_path, shared))
    assert not marker.exists(), "the planted library was loaded"
    assert out["real"], out  # compiled for this process instead
    assert f"not using the cache folder {planted_root}" in stderr
    assert "no trusted cache folder for the master's compiled loop" in stderr and "compiled for this process only" in stderr
    assert not list(shared.glob("dmservo-steploop-*")), "the private build folder is left behind"


def test_a_library_that_does_not_match_its_recorded_digest_is_compiled_again(tmp_path):
    shared = _shared_tmp(tmp_path)
    cache = tmp_path / "mine"
    cache.mkdir(mode=0o700)
    env = _env(tmp_path, shared, DMSERVO_CACHE_DIR=str(cache))
    first, _ = _run(LOAD_LOOP, env)
    assert first["real"] and first["file"].startswith(str(cache))
    marker = tmp_path / "ran-planted-code"
    so = Path(first["file"])
    so.unlink()
    _planted_so(so.parent, marker)  # the same name, other bytes, the recorded digest left as it was
    out, stderr = _run(LOAD_LOOP, env)
    assert not marker.exists(), "a library that is not the one compiled was loaded"
    assert out == first
    assert "does not match the SHA-256 recorded when it was compiled: compiled again" in stderr


# ----------------------------------------------------------------------------------------------
# The rules themselves
# ----------------------------------------------------------------------------------------------
def test_a_new_folder_is_private(tmp_path):
    f = cachedir.private_folder(tmp_path / "root", "a", "b")
    assert f == tmp_path / "root" / "a" / "b"
    for p in (tmp_path / "root", tmp_path / "root" / "a", f):
        assert stat.S_IMODE(p.stat().st_mode) & 0o077 == 0


def test_a_link_at_the_predictable_name_is_refused_not_followed(tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir(mode=0o700)
    (tmp_path / "cache").symlink_to(target)
    with pytest.raises(cachedir.Untrusted, match="is a symbolic link"):
        cachedir.private_folder(tmp_path / "cache", "x", follow=False)
    assert not (target / "x").exists()


def test_a_folder_writable_by_others_is_refused(tmp_path):
    (tmp_path / "c").mkdir()
    (tmp_path / "c").chmod(0o777)
    with pytest.raises(cachedir.Untrusted, match=r"writable by group or others \(mode 777\)"):
        cachedir.private_folder(tmp_path / "c")
    (tmp_path / "c").chmod(0o700)
    (tmp_path / "c" / "sub").mkdir()
    (tmp_path / "c" / "sub").chmod(0o775)
    with pytest.raises(cachedir.Untrusted, match="sub is writable by group or others"):
        cachedir.private_folder(tmp_path / "c", "sub")


def test_a_folder_above_that_others_can_write_is_refused_unless_sticky(tmp_path):
    shared = tmp_path / "open"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(cachedir.Untrusted, match="above the cache folder, is writable by group or others without "
                                                 "the sticky bit"):
        cachedir.private_folder(shared / "cache")
    shared.chmod(0o1777)
    assert cachedir.private_folder(shared / "cache").is_dir()


@pytest.mark.skipif(UID != 0, reason="needs root to give a folder to another user")
def test_a_folder_of_another_user_is_refused(tmp_path):
    (tmp_path / "c").mkdir(mode=0o700)
    os.chown(tmp_path / "c", NOBODY, NOBODY)
    with pytest.raises(cachedir.Untrusted, match=f"owned by uid {NOBODY}, not by this user"):
        cachedir.private_folder(tmp_path / "c")


def test_cache_folder_falls_through_to_the_next_root_and_says_why(tmp_path, monkeypatch, caplog):
    bad = tmp_path / "bad"
    bad.mkdir()
    bad.chmod(0o777)
    monkeypatch.setenv("DMSERVO_CACHE_DIR", str(bad))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    reasons: list[str] = []
    with caplog.at_level(logging.WARNING, logger="fmus.common.cachedir"):
        f = cachedir.cache_folder("k", reasons=reasons)
    assert f == tmp_path / "xdg" / "dmservo" / "k"
    assert reasons and "writable by group or others" in reasons[0]
    assert f"not using the cache folder {bad}" in caplog.text
