"""A build folder records the sources it was built from, and ``ensure_built`` rebuilds a folder
built from other sources (``dmservo paper`` and ``dmservo sweep`` would otherwise run stale FMUs
and say nothing).  No FMU is built here: ``build_all`` is replaced by a recorder."""
from __future__ import annotations

import pytest

from dmservo import build
from ssp.catalogue import SYSTEMS


@pytest.fixture
def fake_build(monkeypatch):
    calls = []

    def build_all(out_dir, stock_binary=False, only=None):
        calls.append(out_dir)
        (out_dir / "ssp").mkdir(parents=True, exist_ok=True)
        for name in SYSTEMS:
            (out_dir / "ssp" / f"{name}.ssp").write_bytes(b"PK")
        (out_dir / build.STAMP).write_text(build.sources_digest() + "\n")
        return []
    monkeypatch.setattr(build, "build_all", build_all)
    return calls


def test_a_folder_built_from_these_sources_is_used_as_it_is(tmp_path, fake_build):
    messages = []
    build.ensure_built(tmp_path, messages.append)
    assert len(fake_build) == 1 and "building the FMUs and SSPs" in messages[0]
    ssps = build.ensure_built(tmp_path, messages.append)
    assert len(fake_build) == 1 and len(messages) == 1
    assert sorted(ssps) == sorted(SYSTEMS)


def test_a_folder_built_from_other_sources_is_rebuilt_and_says_so(tmp_path, fake_build):
    build.ensure_built(tmp_path, lambda m: None)
    (tmp_path / build.STAMP).write_text("0" * 64 + "\n")  # what another checkout's build records
    messages = []
    build.ensure_built(tmp_path, messages.append)
    assert len(fake_build) == 2 and "the sources changed since" in messages[0]
    (tmp_path / build.STAMP).unlink()  # a build folder of a version before the record
    build.ensure_built(tmp_path, messages.append)
    assert len(fake_build) == 3 and "no record of the sources" in messages[1]


def test_the_digest_follows_every_source_file(tmp_path, monkeypatch):
    import importlib.util

    before = build.sources_digest()
    assert before == build.sources_digest()  # deterministic
    pkg = tmp_path / "dmservo_fake"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setattr(build, "SOURCE_PACKAGES", build.SOURCE_PACKAGES + ("dmservo_fake",))
    one = build.sources_digest()
    (pkg / "__init__.py").write_text("X = 2\n")
    assert one != before and build.sources_digest() != one
