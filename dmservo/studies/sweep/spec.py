"""What a robustness study is: the systems, the parameters that vary and how, and the samples.

Pure Python and numpy, no FMI and no Dask: the options become a :class:`StudySpec`, and
:func:`design` turns it into the table of parameter values, in the client before anything runs.
The grammar of ``--vary`` and ``--grid`` is in the README ("Robustness studies"); samples, ids,
scales and why the table does not depend on the workers: ``docs/sweep.md``, "Design".
"""
from __future__ import annotations

import json
import math
import os
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

Value = float | int | bool | str

VARY_FORMS = ("NAME=uniform:LOW:HIGH", "NAME=loguniform:LOW:HIGH", "NAME=normal:MEAN:STD", "NAME=choice:V1,V2,...",
              "NAME1,NAME2,...=scale:DISTRIBUTION")
#: the prefix of a distribution of factors (see "Scales" above)
SCALE = "scale:"
#: a scale's normal needs MEAN >= SCALE_NORMAL_REACH * STD: a factor <= 0 (a reversed order of the
#: scaled values, or a value out of its range: the run then fails with the FMU's message) has a
#: probability below 1e-23 per draw
SCALE_NORMAL_REACH = 10.0
VARY_EXPECTED = "expected " + " | ".join(VARY_FORMS)
GRID_EXPECTED = "expected NAME=V1,V2,... (NAME is component.variable)"
ALGORITHMS = ("gauss-seidel", "jacobi")
#: default |theta_m - theta_ref| beyond which a run counts as diverged, rad (the paper's references
#: stay within 2 rad; a loop that lost the reference by 10 rad is not tracking it any more)
DIVERGENCE_BOUND = 10.0
#: a normal draw beyond MEAN +- NORMAL_REACH * STD has probability below 1e-300: the spec is
#: refused when that reach is not a finite number (its draws could overflow to inf)
NORMAL_REACH = 40.0
#: the most runs (sample ids x systems) one study may have.  The client keeps the draws (8 bytes
#: per sample and varied parameter), one (system, id) key per stored run and, at the end, the table
#: (summarised column by column: about 1 s and 85 MB for a million rows, measured); a million runs
#: is days on one machine and still minutes on a large cluster.  A bigger study is a mistake far more often than a need: split it into
#: studies with other seeds (or output files) and merge their tables.
MAX_RUNS = 1_000_000
#: keys a study file may have
FILE_KEYS = ("systems", "samples", "seed", "vary", "grid", "stop_time", "step_size", "algorithm",
             "divergence_bound", "output_file", "workers", "scheduler")


#: problems a StudySpecError's message lists (all are in its ``problems``)
PROBLEMS_SHOWN = 20
#: the largest study file read: a study is a few lines
MAX_STUDY_FILE_BYTES = 1 << 20


class StudySpecError(ValueError):
    """A study that cannot run as given; ``problems`` lists every reason, each naming its item
    (the message the first :data:`PROBLEMS_SHOWN`)."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        if len(self.problems) == 1:
            super().__init__(self.problems[0])
        else:
            shown = self.problems[:PROBLEMS_SHOWN]
            more = len(self.problems) - len(shown)
            super().__init__(f"{len(self.problems)} problems in the study:\n" + "\n".join(f"  {p}" for p in shown)
                             + (f"\n  ... and {more} more" if more else ""))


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
        if self.kind == "choice":
            return [self.args[i] for i in self.draw_array(rng, n)]
        return [float(x) for x in self.draw_array(rng, n)]

    def draw_array(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """What :meth:`draw` draws, as an array: the numbers, or for ``choice`` the indices."""
        if self.kind == "uniform":
            return rng.uniform(self.args[0], self.args[1], n)
        if self.kind == "loguniform":
            return np.exp(rng.uniform(math.log(self.args[0]), math.log(self.args[1]), n))
        if self.kind == "normal":
            return rng.normal(self.args[0], self.args[1], n)
        if self.kind == "choice":
            return rng.integers(0, len(self.args), n)
        raise AssertionError(self.kind)


def _literal_text(v: Value) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def parse_literal(text: str) -> Value:
    """A choice or grid value: true/false, an int, a finite float, else the text itself (the
    project's one grammar, ``orchestrator.literals``: ``True``, ``1_0`` or `` 5`` are
    texts, which a Real, Integer or Boolean variable then refuses by name)."""
    from orchestrator.literals import parse_value

    return parse_value(text)


def _number(text: str, what: str) -> float:
    from orchestrator.literals import REAL_EXPECTED, is_real

    if not is_real(text):
        raise ValueError(f"{what} {text!r} is not a number (expected {REAL_EXPECTED})")
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{what} {text!r} is not a finite number")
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
        # numpy draws uniform values as LOW + (HIGH - LOW) * x: that difference must be a number
        if kind == "uniform" and not math.isfinite(b - a):
            raise ValueError(f"uniform needs HIGH - LOW to be a finite number, got {b!r} - {a!r} = inf; "
                             "give a narrower range")
        if kind == "normal" and not math.isfinite(abs(a) + NORMAL_REACH * b):
            raise ValueError(f"normal:{a!r}:{b!r}: |MEAN| + {NORMAL_REACH:g} STD is not a finite number, so draws "
                             "would not all be finite; give a smaller MEAN or STD")
        return Distribution(kind, (a, b))
    raise ValueError(f"unknown distribution {kind!r}")


def _check_name(name: str) -> None:
    comp, dot, var = name.partition(".")
    if not dot or not comp.strip() or not var.strip() or name != name.strip():
        raise ValueError(f"{name!r} is not component.variable")


def _scale_problem(d: Distribution) -> str | None:
    """Why ``d`` could draw a factor <= 0 (which would reverse every order between the scaled
    values, F_s >= F_c among them), or None."""
    if d.kind == "choice":
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in d.args):
            return None
        return "a scale's choice needs numbers > 0"
    if d.kind == "normal":
        if d.args[0] >= SCALE_NORMAL_REACH * d.args[1]:
            return None
        return (f"a scale needs factors > 0: normal needs MEAN >= {SCALE_NORMAL_REACH:g} STD, got normal:{d.args[0]!r}:"
                f"{d.args[1]!r}; use loguniform, or a smaller STD")
    if d.args[0] > 0:
        return None
    return f"a scale needs factors > 0: {d.kind} needs LOW > 0, got {d.args[0]!r}"


@dataclass(frozen=True)
class Vary:
    """A varied parameter, or for a scale (``targets`` not empty) the factor that multiplies the
    parameters ``targets``; ``name`` is its column."""

    name: str
    distribution: Distribution
    targets: tuple[str, ...] = ()

    @property
    def sets(self) -> tuple[str, ...]:
        """The parameters this item gives values to."""
        return self.targets or (self.name,)

    def text(self) -> str:
        """The distribution as written on the command line (``scale:`` included)."""
        return (SCALE if self.targets else "") + self.distribution.text()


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
        names = [n.strip() for n in name.split(",")]
        for n in names:
            _check_name(n)
        scale = spec.strip().lower().startswith(SCALE)
        if not scale:
            if len(names) > 1:
                raise ValueError(f"several parameters share one draw only as a scale: {name}=scale:{spec.strip()}")
            return Vary(name, parse_distribution(spec))
        if len(set(names)) != len(names):
            raise ValueError("a parameter is listed twice")
        distribution = parse_distribution(spec.strip()[len(SCALE):])
        why = _scale_problem(distribution)
        if why:
            raise ValueError(why)
        return Vary(f"scale({','.join(names)})", distribution, tuple(names))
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
    def scaled(self) -> list[str]:
        """The parameters set by a scale, in order (each is a column too: its values per system)."""
        return [t for v in self.vary for t in v.targets]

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
            "vary": {v.name: v.text() for v in sorted(self.vary, key=lambda v: v.name)},
            "grid": [[g.name, [_literal_text(x) for x in g.values]] for g in self.grid],
            "stop_time": self.stop_time,
            "step_size": self.step_size,
            "algorithm": self.algorithm,
            "divergence_bound": self.divergence_bound,
        }


def _check_spec(spec: StudySpec, labels: dict[tuple[str, str], str] | None = None) -> list[str]:
    """Every problem of ``spec``; ``labels`` names where a (``"vary"``/``"grid"``, name) came from
    (default ``--vary``/``--grid``; a study file's ``<file>: [vary]``)."""
    labels = labels or {}
    problems = []
    if not spec.systems:
        problems.append("no system: give --system NAME (e.g. sine_facac) or systems = [...] in the study file")
    if len(set(spec.systems)) != len(spec.systems):
        problems.append(f"a system is listed twice: {list(spec.systems)}")
    if not isinstance(spec.samples, int) or isinstance(spec.samples, bool) or spec.samples < 1:
        problems.append(f"samples = {spec.samples!r}: expected an integer >= 1")
    elif spec.samples * spec.grid_points * max(1, len(spec.systems)) > MAX_RUNS:
        runs = spec.samples * spec.grid_points * max(1, len(spec.systems))
        problems.append(f"samples = {spec.samples}: the study would have {runs:.4g} runs ({spec.samples} samples x "
                        f"{spec.grid_points} grid point(s) x {max(1, len(spec.systems))} system(s)); at most {MAX_RUNS} "
                        "runs per study: split it into studies with other seeds or output files")
    if not isinstance(spec.seed, int) or isinstance(spec.seed, bool) or spec.seed < 0:
        problems.append(f"seed = {spec.seed!r}: expected an integer >= 0")
    seen: dict[str, str] = {}
    for where, name in ([(labels.get(("vary", v.name), "--vary"), t) for v in spec.vary for t in v.sets]
                        + [(labels.get(("grid", g.name), "--grid"), g.name) for g in spec.grid]):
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


#: local worker processes per core, at most: each is a Python process of its own (its FMUs loaded)
#: running co-simulations that keep a core busy, so more only add memory and start-up time (a
#: million asked for, the client grew past 800 MB and never got to run); a larger cluster is
#: started apart (``dask scheduler``, ``dask worker``) and given as ``--scheduler``
WORKERS_PER_CORE = 4


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def workers_problem(value: Any) -> str | None:
    """Why ``value`` is not a number of local worker processes, or None (at most
    :data:`WORKERS_PER_CORE` per core of this machine)."""
    if isinstance(value, bool) or not isinstance(value, int):
        return "expected a whole number >= 1 of local worker processes"
    if value < 1:
        return f"expected a whole number >= 1 of local worker processes, got {value}"
    limit = WORKERS_PER_CORE * cores()
    if value > limit:
        return (f"at most {limit} local worker processes here ({WORKERS_PER_CORE} per core, {cores()} "
                f"core{'s' if cores() != 1 else ''}); for more, start a Dask cluster and give --scheduler ADDRESS")
    return None


def _read_study_file(path: Path) -> str:
    """The text of a study file: a regular file of at most :data:`MAX_STUDY_FILE_BYTES`, read with
    that bound (``/dev/zero`` would be read until memory runs out)."""
    import stat

    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise StudySpecError([f"--spec {path}: cannot be read: not a regular file (a study file is a TOML file)"])
        data = f.read(MAX_STUDY_FILE_BYTES + 1)
    if len(data) > MAX_STUDY_FILE_BYTES:
        raise StudySpecError([f"--spec {path}: more than {MAX_STUDY_FILE_BYTES} bytes, too large for a study file "
                              "(a few lines of TOML)"])
    return data.decode("utf-8")


def _file_values(path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(_read_study_file(path))
    except FileNotFoundError:
        raise StudySpecError([f"--spec {path}: no such file"]) from None
    except UnicodeDecodeError as exc:
        raise StudySpecError([f"--spec {path}: not a text file (UTF-8 TOML expected; byte {exc.start}: "
                              f"{exc.reason})"]) from None
    except OSError as exc:
        raise StudySpecError([f"--spec {path}: cannot be read: {exc.strerror or exc}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudySpecError([f"--spec {path}: not valid TOML: {exc}"]) from None
    except RecursionError:  # tomllib recurses per level of nested arrays or tables
        raise StudySpecError([f"--spec {path}: not a study file: its arrays or tables are nested too deeply"]) from None
    problems = []
    unknown = sorted(set(data) - set(FILE_KEYS))
    if unknown:
        shown = ", ".join(unknown[:10]) + (f" and {len(unknown) - 10} more" if len(unknown) > 10 else "")
        problems.append(f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {shown}; "
                        f"expected some of {', '.join(FILE_KEYS)}")
    out: dict[str, Any] = {k: v for k, v in data.items() if k in FILE_KEYS and k not in ("vary", "grid")}
    if "systems" in out:
        s = out["systems"]
        if isinstance(s, str):
            out["systems"] = [s]
        elif not (isinstance(s, list) and all(isinstance(x, str) for x in s)):
            problems.append(f"{path}: systems = {s!r}: expected a list of system names or .ssp paths")
            out.pop("systems")
    if "output_file" in out and (not isinstance(out["output_file"], str) or not out["output_file"].strip()):
        problems.append(f"{path}: output_file = {out.pop('output_file')!r}: expected a file name (a string), "
                        "e.g. \"results/sweep.parquet\"")
    if "scheduler" in out and (not isinstance(out["scheduler"], str) or not out["scheduler"].strip()):
        problems.append(f"{path}: scheduler = {out.pop('scheduler')!r}: expected the address of a Dask scheduler "
                        "(a string), e.g. \"tcp://host:8786\"")
    if "workers" in out:
        why = workers_problem(out["workers"])
        if why:
            problems.append(f"{path}: workers = {out.pop('workers')!r}: {why}")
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
    for v in cli_vary + cli_grid:  # an option replaces the file's entries of the parameters it sets
        sets = set(v.sets if isinstance(v, Vary) else (v.name,))
        base["vary"] = [x for x in base["vary"] if not sets & set(x.sets)]
        base["grid"] = [x for x in base["grid"] if x.name not in sets]
    merged_vary = tuple(base["vary"]) + tuple(cli_vary)
    merged_grid = tuple(base["grid"]) + tuple(cli_grid)

    def pick(cli, key, default):
        return cli if cli is not None else base.get(key, default)

    n = pick(samples, "samples", None)
    if n is None:
        if cli_vary:
            problems.append("--samples N is required with --vary (the number of random draws)")
            n = 1
        elif merged_vary:
            problems.append(f"{spec_file}: samples = N is required with [vary] (the number of random draws), "
                            "or give --samples N")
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
    labels = {(kind, x.name): f"{spec_file}: [{kind}]" for kind in ("vary", "grid") for x in base[kind]}
    problems += _check_spec(spec, labels)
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
        kinds[v.name] = column_kind(v.distribution.args) if v.distribution.kind == "choice" and not v.targets else "float"
    for g in spec.grid:
        kinds[g.name] = column_kind(g.values)
    kinds.update({name: "float" for name in spec.scaled})
    return kinds


class Design:
    """The parameter values of every sample id, computed on demand: ``Design(spec)[id] =
    {name: value}``, ``len()`` = ``spec.n_ids``.  Only the random draws are held (one array of
    ``samples`` numbers per varied parameter), not a row per id."""

    def __init__(self, spec: StudySpec):
        self.spec = spec
        self.kinds = parameter_kinds(spec)
        self._draws = {}
        for v in spec.vary:
            # for choice the indices: the values are looked up per row
            self._draws[v.name] = ("choice" if v.distribution.kind == "choice" else "number",
                                   v.distribution.draw_array(generator(spec.seed, v.name), spec.samples))
        self._choices = {v.name: v.distribution.args for v in spec.vary}
        self._sizes = [len(g.values) for g in spec.grid]
        self._points = spec.grid_points

    def __len__(self) -> int:
        return self.spec.n_ids

    def __getitem__(self, i: int) -> dict[str, Value]:
        if not 0 <= i < len(self):
            raise IndexError(f"sample id {i} is outside 0..{len(self) - 1}")
        s, g = divmod(i, self._points)
        row: dict[str, Value] = {}
        for name, (how, values) in self._draws.items():
            row[name] = self._choices[name][int(values[s])] if how == "choice" else float(values[s])
        # grid point g in mixed radix, the last axis fastest (itertools.product's order)
        digits = []
        for size in reversed(self._sizes):
            g, d = divmod(g, size)
            digits.append(d)
        for axis, d in zip(self.spec.grid, reversed(digits)):
            row[axis.name] = axis.values[d]
        return {k: _as_kind(row[k], self.kinds[k]) for k in self.spec.names}


def applied(spec: StudySpec, row: dict[str, Value], nominal: dict[str, float]) -> dict[str, Value]:
    """What a run of a system sets, from a design row: the row's values, each scale factor
    replaced by its parameters, ``nominal[name] * factor`` (``nominal``: the system's values of
    ``spec.scaled``, which it would run with otherwise)."""
    out = dict(row)
    for v in spec.vary:
        if v.targets:
            factor = out.pop(v.name)
            out.update({t: float(nominal[t]) * float(factor) for t in v.targets})
    return out


def design(spec: StudySpec) -> list[dict[str, Value]]:
    """The parameter values of every sample id as a list, ``design(spec)[id] = {name: value}``
    (:class:`Design` computes them one at a time)."""
    d = Design(spec)
    return [d[i] for i in range(len(d))]


def identity_json(identity: dict) -> str:
    """Canonical JSON of an identity (sorted keys, no spaces) for fingerprints and comparisons."""
    return json.dumps(identity, sort_keys=True, separators=(",", ":"))
