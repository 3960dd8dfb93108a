"""Shared fixtures (the project's FMUs built once per test session into a temporary folder) and
the test tiers.

The tier is the folder: ``unit/`` builds nothing (pure models, the master on in-process fakes, file
formats: ``python -m pytest -m "not integration"`` runs it); ``integration/`` builds the project's
FMUs and runs them; ``interop/`` runs them in other tools (fmpy's checks, libcosim, Ecos, C hosts,
the FMU container). The last two are marked ``integration`` here. A test in ``unit/`` that builds
an FMU, itself or through a fixture, fails: the functions that make one (:data:`BUILDERS`) and
``dmservo build`` started as a process refuse to run outside the integration tier (:func:`_guard`).
"""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_harness import HAVE_NATIVE_WRAPPER

#: (module, attribute path) of every function that makes an FMU or a binary shipped in one: the
#: project's build, one FMU of it, a model compiled ahead of time (Cython and gcc, as dmservo build
#: does), pythonfmu's builder (the tests' probe FMUs) and the C test FMUs (tests/c_fmus.py)
BUILDERS = (("dmservo.build", "build_all"), ("dmservo.build.fmu", "build_fmu"), ("dmservo.build.aot", "compile_module"),
            ("dmservo.build.aot", "compile_bytes"), ("pythonfmu.builder", "FmuBuilder.build_FMU"), ("c_fmus", "build_c_fmu"),
            ("c_fmus", "build_c_fmu3"))
_BUILDER_NAMES = frozenset(path.rsplit(".", 1)[-1] for _, path in BUILDERS)


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory) -> dict[str, Path]:
    """{model identifier: path} of every FMU, built by ``dmservo build`` into a temporary folder."""
    from dmservo.build import build_all

    out = tmp_path_factory.mktemp("build")
    paths = build_all(out, stock_binary=not HAVE_NATIVE_WRAPPER)
    return {p.stem: p for p in paths if p.suffix == ".fmu" and p.parent.name == "fmus"}


@pytest.fixture(scope="session")
def built_fmi3_fmus(built_fmus) -> dict[str, Path]:
    """{model identifier: path} of the FMI 3.0 edition of every FMU, from the same build."""
    if not HAVE_NATIVE_WRAPPER:
        pytest.skip("the FMI 3.0 editions need the project's native wrapper (gcc and Python's headers)")
    return {name: path.parent.parent / "fmi3" / path.name for name, path in built_fmus.items()}


# -- the tiers ---------------------------------------------------------------------------------------
HERE = Path(__file__).resolve().parent
#: folder -> whether its tests are in the integration tier
TIERS = {"unit": False, "integration": True, "interop": True}
# the test modules import each other's helpers by module name, whichever folder holds them
for _tier in TIERS:
    sys.path.insert(0, str(HERE / _tier))


def pytest_collection_modifyitems(config, items):
    for item in items:
        rel = Path(str(item.path)).resolve().relative_to(HERE)
        tier = rel.parts[0] if len(rel.parts) > 1 else None
        if tier not in TIERS:
            raise pytest.UsageError(f"{rel}: a test module belongs in one of tests/{', tests/'.join(TIERS)}")
        if TIERS[tier]:
            item.add_marker(pytest.mark.integration)
        elif item.get_closest_marker("integration") is not None:
            raise pytest.UsageError(f"{item.nodeid} is marked integration: move it to tests/integration")


class BuildOutsideIntegrationTier(AssertionError):
    """A test not marked ``integration`` built an FMU."""


_current: list = [None]  # the item being set up, run or torn down


def _refuse(what: str) -> None:
    item = _current[0]
    if item is not None and item.get_closest_marker("integration") is None:
        raise BuildOutsideIntegrationTier(
            f"{item.nodeid} builds FMUs ({what}) but is not marked integration: mark it "
            "@pytest.mark.integration, or have it use a fixture that builds (e.g. built_fmus)")


def _guarded(what: str, function):
    def guarded(*args, **kwargs):
        _refuse(what)
        return function(*args, **kwargs)
    guarded.__wrapped__ = function
    return guarded


class _GuardedPopen(subprocess.Popen):
    """``dmservo build`` (``dmservo.cli build``, ``python -m dmservo build``) as a process."""

    def __init__(self, args, *rest, **kwargs):
        words = [str(a) for a in args] if isinstance(args, (list, tuple)) else str(args).split()
        if "build" in words and any(w.endswith(("dmservo", "dmservo.cli")) for w in words[:words.index("build")]):
            _refuse("dmservo build, as a process")
        super().__init__(args, *rest, **kwargs)


def _guard() -> None:
    import importlib

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # c_fmus, as the test modules import it
    for module_name, path in BUILDERS:
        owner = importlib.import_module(module_name)
        *outer, name = path.split(".")
        for part in outer:
            owner = getattr(owner, part)
        function = getattr(owner, name)
        if isinstance(owner, type):  # a static method: keep it one
            setattr(owner, name, staticmethod(_guarded(f"{module_name}.{path}", function)))
        else:
            setattr(owner, name, _guarded(f"{module_name}.{path}", function))
    subprocess.Popen = _GuardedPopen


def pytest_configure(config):
    # the checkout's compiled models (pip install -e .) must be those of its sources: after a source
    # changed they are compiled again here, once, before anything imports them (dmservo/build/aot.py)
    from dmservo.build.aot import refresh_in_place

    refresh_in_place()
    _guard()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current[0] = item
    try:
        yield
    finally:
        _current[0] = None


@pytest.fixture
def sigint_handled():
    """Python's own SIGINT handler for the test: a shell that starts the tests in the background
    (or CI under nohup) hands them SIGINT ignored, and an ignored Ctrl-C interrupts nothing."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)
