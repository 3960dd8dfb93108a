"""What a robustness study is: the systems, the parameters that vary and how, and the samples.

Pure Python and numpy, no FMI and no Dask: ``dmservo sweep`` (``dmservo/sweep.py``) parses its
options into a :class:`StudySpec` here, and :func:`design` turns the spec into the table of
parameter values, all of it in the client before anything runs.

Grammar (the command line and the study file say the same)::

    --vary NAME=uniform:LOW:HIGH       uniform on [LOW, HIGH)
    --vary NAME=loguniform:LOW:HIGH    log-uniform, 0 < LOW < HIGH
    --vary NAME=normal:MEAN:STD        normal, STD > 0 (not truncated: a draw may leave the
                                       FMU's range; that sample then fails with the FMU's message)
    --vary NAME=choice:V1,V2,...       one of the values, equally likely (numbers, true/false, text)
    --grid NAME=V1,V2,...              every value, for every sample

NAME is ``component.variable`` as in ``dmservo simulate --param``.

Samples and ids.  With P grid points (the Cartesian product of the ``--grid`` axes in the order
given, the last axis fastest; P = 1 without a grid) and N samples, the study has N·P sample ids:
id ``s·P + g`` is random draw ``s`` at grid point ``g``.  Every system of the study runs every id
with the same values (common random numbers: the systems are compared on the same plants).

Determinism.  The draws of parameter NAME come from ``numpy.random.Generator(PCG64(SeedSequence(
seed, spawn_key=(crc32(NAME),))))``, ``N`` at once.  So a value depends only on the seed, the
name, the distribution and the draw index: not on the number of workers, not on the order of the
``--vary`` options, and the first N draws stay the same when N grows (a study can be extended).
"""
from __future__ import annotations

import itertools
import json
import math
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

Value = float | int | bool | str

VARY_FORMS = ("NAME=uniform:LOW:HIGH", "NAME=loguniform:LOW:HIGH", "NAME=normal:MEAN:STD", "NAME=choice:V1,V2,...")
VARY_EXPECTED = "expected " + " | ".join(VARY_FORMS)
GRID_EXPECTED = "expected NAME=V1,V2,... (NAME is component.variable)"
ALGORITHMS = ("gauss-seidel", "jacobi")
#: default |theta_m - theta_ref| beyond which a run counts as diverged, rad (the paper's references
#: stay within 2 rad; a loop that lost the reference by 10 rad is not tracking it any more)
DIVERGENCE_BOUND = 10.0
#: keys a study file may have
FILE_KEYS = ("systems", "samples", "seed", "vary", "grid", "stop_time", "step_size", "algorithm",
             "divergence_bound", "output_file", "workers", "scheduler")


class StudySpecError(ValueError):
    """A study that cannot run as given; ``problems`` lists every reason, each naming its item."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        if len(self.problems) == 1:
            super().__init__(self.problems[0])
        else:
            super().__init__(f"{len(self.problems)} problems in the study:\n" + "\n".join(f"  {p}" for p in self.problems))


# ----------------------------------------------------------------------------------------------
# Distributions
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """``kind`` (uniform, loguniform, normal, choice) and its arguments."""

    kind: str
    args: tuple[Value, ...]

    def text(self) -> str:
        """The spec text, as it would be written on the command line."""
        if self.kind == "choice":
            return "choice:" + ",".join(_literal_text(v) for v in self.args)
        return f"{self.kind}:" + ":".join(repr(float(a)) for a in self.args)

    def draw(self, rng: np.random.Generator, n: int) -> list[Value]:
        """``n`` values, in order (the first k do not depend on n)."""
        if self.kind == "uniform":
            return [float(x) for x in rng.uniform(self.args[0], self.args[1], n)]
        if self.kind == "loguniform":
            return [float(x) for x in np.exp(rng.uniform(math.log(self.args[0]), math.log(self.args[1]), n))]
        if self.kind == "normal":
            return [float(x) for x in rng.normal(self.args[0], self.args[1], n)]
        if self.kind == "choice":
            return [self.args[i] for i in rng.integers(0, len(self.args), n)]
        raise AssertionError(self.kind)


def _literal_text(v: Value) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def parse_literal(text: str) -> Value:
    """A choice or grid value: an int, a float, true/false, else the text itself."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        x = float(t)
    except ValueError:
        return t
    if not math.isfinite(x):
        raise ValueError(f"{t!r} is not a finite number")
    return x


def _number(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ValueError(f"{what} {text.strip()!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} {text.strip()!r} is not a finite number")
    return x


def parse_distribution(text: str) -> Distribution:
    """``uniform:0.2:0.6`` and the like -> :class:`Distribution`; ValueError saying what is wrong."""
    kind, sep, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if not sep:
        raise ValueError("no distribution given")
    if kind == "choice":
        items = [s for s in rest.split(",")]
        if not rest.strip() or any(not s.strip() for s in items):
            raise ValueError("choice needs one or more comma-separated values, e.g. choice:0.2,0.4")
        return Distribution("choice", tuple(parse_literal(s) for s in items))
    if kind in ("uniform", "loguniform", "normal"):
        parts = rest.split(":")
        names = ("MEAN", "STD") if kind == "normal" else ("LOW", "HIGH")
        if len(parts) != 2:
            raise ValueError(f"{kind} takes 2 numbers {kind}:{names[0]}:{names[1]}, got {len(parts)} ({rest!r})")
        a, b = (_number(p, n) for p, n in zip(parts, names))
        if kind == "normal" and not b > 0:
            raise ValueError(f"normal needs STD > 0, got {b!r}")
        if kind != "normal" and not a < b:
            raise ValueError(f"{kind} needs LOW < HIGH, got LOW = {a!r}, HIGH = {b!r}")
        if kind == "loguniform" and not a > 0:
            raise ValueError(f"loguniform needs 0 < LOW, got LOW = {a!r}")
        return Distribution(kind, (a, b))
    raise ValueError(f"unknown distribution {kind!r}")


def _check_name(name: str) -> None:
    comp, dot, var = name.partition(".")
    if not dot or not comp.strip() or not var.strip() or name != name.strip():
        raise ValueError(f"{name!r} is not component.variable")


@dataclass(frozen=True)
class Vary:
    name: str
    distribution: Distribution


@dataclass(frozen=True)
class GridAxis:
    name: str
    values: tuple[Value, ...]


def parse_vary(text: str, where: str = "--vary") -> Vary:
    """``NAME=SPEC`` -> :class:`Vary`; :class:`StudySpecError` naming the item and the forms expected."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    try:
        if not sep or not name:
            raise ValueError("no NAME=")
        _check_name(name)
        return Vary(name, parse_distribution(spec))
    except ValueError as exc:
        raise StudySpecError([f"{where} {text!r}: {exc}; {VARY_EXPECTED}"]) from None


def parse_grid(text: str, where: str = "--grid") -> GridAxis:
    """``NAME=V1,V2,...`` -> :class:`GridAxis`."""
    name, sep, values = text.partition("=")
    name = name.strip()
    try:
        if not sep or not name:
            raise ValueError("no NAME=")
        _check_name(name)
        items = values.split(",")
        if not values.strip() or any(not s.strip() for s in items):
            raise ValueError("needs one or more comma-separated values")
        parsed = tuple(parse_literal(s) for s in items)
        if len(set(map(repr, parsed))) != len(parsed):
            raise ValueError("a value is listed twice")
        return GridAxis(name, parsed)
    except ValueError as exc:
        raise StudySpecError([f"{where} {text!r}: {exc}; {GRID_EXPECTED}"]) from None


# ----------------------------------------------------------------------------------------------
# The study
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudySpec:
    """A study: every system runs every sample id (see the module docstring).

    ``stop_time``/``step_size`` in s (None: the SSP's DefaultExperiment stop time and base
    step); ``divergence_bound`` in rad.
    """

    systems: tuple[str, ...]
    samples: int
    seed: int = 0
    vary: tuple[Vary, ...] = ()
    grid: tuple[GridAxis, ...] = ()
    stop_time: float | None = None
    step_size: float | None = None
    algorithm: str = "gauss-seidel"
    divergence_bound: float = DIVERGENCE_BOUND
    extra: dict = field(default_factory=dict, compare=False)  # output_file, workers, scheduler of a file

    @property
    def names(self) -> list[str]:
        """The parameter columns, in order: the varied ones, then the grid axes."""
        return [v.name for v in self.vary] + [g.name for g in self.grid]

    @property
    def grid_points(self) -> int:
        return math.prod(len(g.values) for g in self.grid) if self.grid else 1

    @property
    def n_ids(self) -> int:
        return self.samples * self.grid_points

    def identity(self) -> dict[str, Any]:
        """What the results depend on, as plain JSON data (no samples: a study may be extended)."""
        return {
            "systems": list(self.systems),
            "seed": self.seed,
            "vary": {v.name: v.distribution.text() for v in sorted(self.vary, key=lambda v: v.name)},
            "grid": [[g.name, [_literal_text(x) for x in g.values]] for g in self.grid],
            "stop_time": self.stop_time,
            "step_size": self.step_size,
            "algorithm": self.algorithm,
            "divergence_bound": self.divergence_bound,
        }


def _check_spec(spec: StudySpec) -> list[str]:
    problems = []
    if not spec.systems:
        problems.append("no system: give --system NAME (e.g. sine_facac) or systems = [...] in the study file")
    if len(set(spec.systems)) != len(spec.systems):
        problems.append(f"a system is listed twice: {list(spec.systems)}")
    if not isinstance(spec.samples, int) or isinstance(spec.samples, bool) or spec.samples < 1:
        problems.append(f"samples = {spec.samples!r}: expected an integer >= 1")
    if not isinstance(spec.seed, int) or isinstance(spec.seed, bool) or spec.seed < 0:
        problems.append(f"seed = {spec.seed!r}: expected an integer >= 0")
    seen: dict[str, str] = {}
    for where, name in [("--vary", v.name) for v in spec.vary] + [("--grid", g.name) for g in spec.grid]:
        if name in seen:
            problems.append(f"{where} {name}: {name} is already given by {seen[name]}; give each parameter once")
        seen.setdefault(name, where)
    for what in ("stop_time", "step_size"):
        v = getattr(spec, what)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0):
            problems.append(f"{what} = {v!r}: expected a number of seconds > 0")
    if spec.algorithm not in ALGORITHMS:
        problems.append(f"algorithm = {spec.algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
    b = spec.divergence_bound
    if isinstance(b, bool) or not isinstance(b, (int, float)) or not b > 0:
        problems.append(f"divergence_bound = {b!r}: expected a number of rad > 0")
    return problems


def _file_values(path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StudySpecError([f"--spec {path}: no such file"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudySpecError([f"--spec {path}: not valid TOML: {exc}"]) from None
    problems = []
    unknown = sorted(set(data) - set(FILE_KEYS))
    if unknown:
        problems.append(f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                        f"expected some of {', '.join(FILE_KEYS)}")
    out: dict[str, Any] = {k: v for k, v in data.items() if k in FILE_KEYS and k not in ("vary", "grid")}
    if "systems" in out:
        s = out["systems"]
        if isinstance(s, str):
            out["systems"] = [s]
        elif not (isinstance(s, list) and all(isinstance(x, str) for x in s)):
            problems.append(f"{path}: systems = {s!r}: expected a list of system names or .ssp paths")
            out.pop("systems")
    for table in ("vary", "grid"):
        value = data.get(table, {})
        if not isinstance(value, dict):
            problems.append(f"{path}: {table} must be a table ([{table}]) of \"component.variable\" = ...")
            value = {}
        out[table] = value
    vary, grid = [], []
    for name, v in out["vary"].items():
        if not isinstance(v, str):
            problems.append(f"{path}: [vary] {name} = {v!r}: expected a string such as \"uniform:0.2:0.6\"; {VARY_EXPECTED}")
            continue
        try:
            vary.append(parse_vary(f"{name}={v}", where=f"{path}: [vary]"))
        except StudySpecError as exc:
            problems += exc.problems
    for name, v in out["grid"].items():
        if isinstance(v, list) and v and all(isinstance(x, (int, float, bool, str)) for x in v):
            text = ",".join(_literal_text(x) for x in v)
        elif isinstance(v, str):
            text = v
        else:
            problems.append(f"{path}: [grid] {name} = {v!r}: expected a non-empty list of values, e.g. [500, 560, 620]")
            continue
        try:
            grid.append(parse_grid(f"{name}={text}", where=f"{path}: [grid]"))
        except StudySpecError as exc:
            problems += exc.problems
    if problems:
        raise StudySpecError(problems)
    out["vary"], out["grid"] = vary, grid
    return out


def build_spec(*, spec_file: Path | str | None = None, systems: Sequence[str] = (), samples: int | None = None,
               seed: int | None = None, vary: Sequence[str] = (), grid: Sequence[str] = (),
               stop_time: float | None = None, step_size: float | None = None, algorithm: str | None = None,
               divergence_bound: float | None = None) -> StudySpec:
    """The study from a study file (TOML, optional) and command-line values, which beat it.

    ``--system`` options replace the file's list; a ``--vary``/``--grid`` of a name the file also
    has replaces that entry.  Every problem found is raised at once in a :class:`StudySpecError`.
    """
    base: dict[str, Any] = _file_values(Path(spec_file)) if spec_file is not None else {"vary": [], "grid": []}
    problems: list[str] = []
    cli_vary, cli_grid = [], []
    for text in vary:
        try:
            cli_vary.append(parse_vary(text))
        except StudySpecError as exc:
            problems += exc.problems
    for text in grid:
        try:
            cli_grid.append(parse_grid(text))
        except StudySpecError as exc:
            problems += exc.problems
    for v in cli_vary + cli_grid:
        base["vary"] = [x for x in base["vary"] if x.name != v.name]
        base["grid"] = [x for x in base["grid"] if x.name != v.name]
    merged_vary = tuple(base["vary"]) + tuple(cli_vary)
    merged_grid = tuple(base["grid"]) + tuple(cli_grid)

    def pick(cli, key, default):
        return cli if cli is not None else base.get(key, default)

    n = pick(samples, "samples", None)
    if n is None:
        if merged_vary:
            problems.append("--samples N is required with --vary (the number of random draws)")
            n = 1
        else:
            n = 1  # a plain grid (or the nominal plant): each point once
    spec = StudySpec(
        systems=tuple(systems) if systems else tuple(base.get("systems", ())),
        samples=n,
        seed=pick(seed, "seed", 0),
        vary=merged_vary,
        grid=merged_grid,
        stop_time=pick(stop_time, "stop_time", None),
        step_size=pick(step_size, "step_size", None),
        algorithm=pick(algorithm, "algorithm", "gauss-seidel"),
        divergence_bound=pick(divergence_bound, "divergence_bound", DIVERGENCE_BOUND),
        extra={k: base[k] for k in ("output_file", "workers", "scheduler") if k in base},
    )
    problems += _check_spec(spec)
    if problems:
        raise StudySpecError(problems)
    return spec


# ----------------------------------------------------------------------------------------------
# The design table
# ----------------------------------------------------------------------------------------------
def generator(seed: int, name: str) -> np.random.Generator:
    """The random stream of parameter ``name`` (independent of every other name's)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),))))


def column_kind(values: Sequence[Value]) -> str:
    """The table type of a parameter column: "bool", "int", "float" or "string"."""
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if any(isinstance(v, (bool, str)) for v in values):
        return "string"
    if all(isinstance(v, int) for v in values):
        return "int"
    return "float"


def _as_kind(v: Value, kind: str) -> Value:
    if kind == "float":
        return float(v)
    if kind == "string":
        return _literal_text(v)
    return v


def parameter_kinds(spec: StudySpec) -> dict[str, str]:
    """``{name: kind}`` of every parameter column (see :func:`column_kind`)."""
    kinds = {}
    for v in spec.vary:
        kinds[v.name] = column_kind(v.distribution.args) if v.distribution.kind == "choice" else "float"
    for g in spec.grid:
        kinds[g.name] = column_kind(g.values)
    return kinds


def design(spec: StudySpec) -> list[dict[str, Value]]:
    """The parameter values of every sample id, ``design(spec)[id] = {name: value}``."""
    kinds = parameter_kinds(spec)
    draws = {v.name: v.distribution.draw(generator(spec.seed, v.name), spec.samples) for v in spec.vary}
    points = list(itertools.product(*[g.values for g in spec.grid])) if spec.grid else [()]
    rows = []
    for s in range(spec.samples):
        random_part = {name: values[s] for name, values in draws.items()}
        for point in points:
            row = dict(random_part)
            row.update({g.name: x for g, x in zip(spec.grid, point)})
            rows.append({k: _as_kind(row[k], kinds[k]) for k in spec.names})
    return rows


def identity_json(identity: dict) -> str:
    """Canonical JSON of an identity (sorted keys, no spaces) for fingerprints and comparisons."""
    return json.dumps(identity, sort_keys=True, separators=(",", ":"))
