"""Compiles the FMUs' models ahead of time for in-process use at ``pip install`` (``dmservo/build/aot.py``).

The metadata is in pyproject.toml; this file only adds the compiled modules: each model's pure
source (``kernel.py``, ``law.py``, ``signals.py``) and the value store (``values.py``), compiled by
Cython with the types of the ``.pxd`` beside it into ``_<name>_aot.abi3.so`` beside the source,
with its record (``_<name>_aot.sha256``), by the same function and flags as ``dmservo build``.
"""
import importlib.util
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
# dmservo/build/aot.py by its path: the package is not installed yet (standard library only at its top)
_spec = importlib.util.spec_from_file_location("_dmservo_aot", ROOT / "dmservo" / "build" / "aot.py")
aot = sys.modules["_dmservo_aot"] = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(aot)


def _module(ext):
    return next(m for m in aot.MODULES if f"{m.package}.{m.module}" == ext.name)


class BuildCompiledModels(build_ext):
    """Each extension is one of aot.MODULES, compiled by aot.compile_bytes, its record beside it (also
    where an editable install copies the library into the checkout)."""

    def build_extension(self, ext):
        module = _module(ext)
        data = aot.compile_bytes(module, ROOT / module.folder, ROOT / "fmus" / "common" / "native")
        source = (ROOT / module.folder / f"{module.name}.py").read_bytes()
        aot.write_library(Path(self.get_ext_fullpath(ext.name)), data, module, source)

    def copy_extensions_to_source(self):
        super().copy_extensions_to_source()
        build_py = self.get_finalized_command("build_py")
        for ext in self.extensions:
            inplace, regular = self._get_inplace_equivalent(build_py, ext)
            record = _module(ext).record_name
            self.copy_file(str(Path(regular).with_name(record)), str(Path(inplace).with_name(record)),
                           level=self.verbose)

    def _get_output_mapping(self):
        yield from super()._get_output_mapping()
        if self.inplace:
            build_py = self.get_finalized_command("build_py")
            for ext in self.extensions:
                inplace, regular = self._get_inplace_equivalent(build_py, ext)
                record = _module(ext).record_name
                yield str(Path(regular).with_name(record)), str(Path(inplace).with_name(record))


setup(
    ext_modules=[Extension(f"{m.package}.{m.module}", [f"{m.folder}/{m.name}.py"], py_limited_api=True)
                 for m in aot.MODULES],
    cmdclass={"build_ext": BuildCompiledModels},
)
