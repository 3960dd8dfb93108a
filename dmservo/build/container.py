"""One FMU of a whole system: an SSP packed into an FMU Container (fmu-manipulation-toolbox).

``dmservo container build/ssp/sine_facac.ssp -o build/container/sine_facac.fmu`` writes
``fmucontainer``'s CSV description from the SSD (a rule per component, a link per connection, every
output connector, every parameter binding, the SSD's base step) and runs it; how the container
couples its FMUs: README, "One FMU for the whole loop". Needs the test extra.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from dmservo.fileio import write_atomic


def _literal(type_: str, value) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Real":
        return repr(float(value))
    return str(value)


def container_description(ssd: Path) -> tuple[str, dict[str, Path], float, tuple[float | None, float | None]]:
    """(CSV text, {FMU file name: path}, internal step, (start, stop)) of the system in ``ssd``."""
    from orchestrator.errors import SystemStructureError, errors_of
    from orchestrator.structure import read_system_structure

    structure, problems = read_system_structure(ssd)
    if structure is None or errors_of(problems):
        raise SystemStructureError(str(ssd), problems)
    if structure.experiment.step_size is None:
        raise ValueError(f"{ssd}: no base step (osp:FixedStepAlgorithm baseStepSize): the container needs one")
    fmus: dict[str, Path] = {}
    file_of: dict[str, str] = {}
    rows = ["rule;from_fmu;from_port;to_fmu;to_port"]
    for comp in structure.components:
        path = (structure.folder / comp.source).resolve()
        name = path.name
        if name in fmus and fmus[name] != path:
            raise ValueError(f"{ssd}: two FMUs named {name}")
        if name in file_of.values():
            raise ValueError(f"{ssd}: component {comp.name!r} uses {name} again; fmucontainer embeds each FMU file once")
        fmus[name], file_of[comp.name] = path, name
        rows.append(f"FMU;{name};;;")
    for conn in structure.connections:
        rows.append(f"LINK;{file_of[conn.start_element]};{conn.start_connector};"
                    f"{file_of[conn.end_element]};{conn.end_connector}")
    for comp in structure.components:
        for connector in comp.connectors.values():
            if connector.kind == "output":
                rows.append(f"OUTPUT;{file_of[comp.name]};{connector.name};;{comp.name}.{connector.name}")
        values = {}
        for pset in comp.parameter_sets:
            for p in pset.values:
                values[p.name] = p  # later bindings win
        for p in values.values():
            rows.append(f"START;{file_of[comp.name]};{p.name};{_literal(p.type, p.value)};")
    exp = structure.experiment
    return "\n".join(rows) + "\n", fmus, exp.step_size, (exp.start_time, exp.stop_time)


def _finish_model_description(fmu: Path, start: float | None, stop: float | None) -> None:
    """Two fixes to fmucontainer's modelDescription.xml, so that ``fmpy validate`` passes.

    * DefaultExperiment: fmucontainer takes start and stop from the first FMU (ours have none);
      the container gets the SSD's.
    * InitialUnknowns: fmucontainer lists its outputs there although it declares them
      ``initial="exact"``; FMI 2.0 (section 2.2.8) lists only outputs with initial "approx" or
      "calculated", so those entries are dropped (and the element, if it is left empty).
    """
    from lxml import etree

    with zipfile.ZipFile(fmu) as z:
        entries = [(i, z.read(i)) for i in z.infolist()]
    out = []
    for info, data in entries:
        if info.filename == "modelDescription.xml":
            root = etree.fromstring(data)
            experiment = root.find("DefaultExperiment")
            if experiment is None:
                raise RuntimeError(f"{fmu}: no DefaultExperiment in the container's modelDescription.xml")
            for key, value in (("startTime", start), ("stopTime", stop)):
                if value is not None:
                    experiment.set(key, repr(float(value)))
            variables = root.find("ModelVariables").findall("ScalarVariable")
            initial = root.find("ModelStructure/InitialUnknowns")
            if initial is not None:
                for unknown in initial.findall("Unknown"):
                    if variables[int(unknown.get("index")) - 1].get("initial") == "exact":
                        initial.remove(unknown)
                if len(initial) == 0:
                    initial.getparent().remove(initial)
            data = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
        out.append((info, data))
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in out:
            z.writestr(info, data)


def build_container(ssp: Path | str, out: Path | str, *, sequential: bool = False) -> Path:
    """Pack the system of ``ssp`` (an .ssp, a folder or an .ssd) into the FMU ``out``; return ``out``.

    ``sequential=True`` asks for fmucontainer's sequential mode (classic Gauss-Seidel in the SSD's
    component order, not the project master's variant); the default is its parallel (Jacobi) mode.
    Raises RuntimeError with fmucontainer's messages when it fails or skips a line.
    """
    from orchestrator.archive import unpacked_ssp

    out = Path(out)
    model = re.sub(r"\W", "_", out.stem)
    with unpacked_ssp(Path(ssp)) as ssd, tempfile.TemporaryDirectory(prefix="dmservo_container_") as tmp:
        csv_text, fmus, step, (start, stop) = container_description(ssd)
        work = Path(tmp)
        for name, path in fmus.items():
            shutil.copyfile(path, work / name)
        (work / f"{model}.csv").write_text(csv_text)
        cmd = [sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmucontainer", "-container",
               f"{model}.csv:{step!r}", "-fmu-directory", str(work), "-no-auto-input", "-no-auto-output",
               "-no-auto-link"] + (["-sequential"] if sequential else [])
        r = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
        log = r.stdout + r.stderr
        # fmucontainer skips a bad CSV line with an ERROR and goes on: treat any ERROR as a failure
        errors = [line for line in log.splitlines() if "ERROR" in line or "CRITICAL" in line]
        built = work / f"{model}.fmu"
        if r.returncode != 0 or errors or not built.is_file():
            raise RuntimeError(f"fmucontainer failed for {ssp} (exit {r.returncode}):\n" + ("\n".join(errors) or log))
        _finish_model_description(built, start, stop)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(out, built.read_bytes())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dmservo container", description=__doc__.split("\n\n")[0])
    parser.add_argument("ssp", help="the system: an .ssp archive, a folder or an .ssd")
    parser.add_argument("-o", "--output-file", help="the container FMU (default: build/container/<system>.fmu)")
    parser.add_argument("--sequential", action="store_true", help="fmucontainer's sequential mode (default: parallel)")
    args = parser.parse_args(argv)
    out = Path(args.output_file or Path("build") / "container" / f"{Path(args.ssp).stem}.fmu")
    try:
        print(build_container(args.ssp, out, sequential=args.sequential))
    except (RuntimeError, ValueError) as exc:
        print(f"dmservo container: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
