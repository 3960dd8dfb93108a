"""The ``dmservo`` command line: one subcommand per job, errors as one line and a non-zero exit."""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from pathlib import Path

#: the exit status after SIGTERM (128 + the signal's number, the shell's convention)
EXIT_TERMINATED = 128 + signal.SIGTERM
#: the signals that end a command the way SIGTERM does (a closed terminal, Ctrl-\); exit 128 + N
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM (SIGHUP, SIGQUIT), as KeyboardInterrupt is on Ctrl-C,
    so that every ``finally`` runs: the FMUs are freed, their temporary folders and the SSP's
    extraction removed, a ``.partial`` result file deleted, a sweep's cluster closed.  (Python's
    default for these signals is to die at once, leaving all of those behind.)  A BaseException,
    so that no ``except Exception`` takes it for a failure."""


class _StopWhenTerminated:
    """An observer of the run that raises :class:`Terminated` at the next row once SIGTERM came.

    The signal handler raises at once, but Python code that C calls may lose the exception: a
    ctypes callback (the FMU's logger) prints and drops it, the FMU wrapper clears errors of its
    log queue.  The run would then go on to its end; this makes it stop at the next row."""

    def __init__(self, state: dict) -> None:
        self.state = state

    def start(self, columns, n_rows) -> None:
        pass

    def record(self, time, values) -> None:
        if self.state["terminated"]:
            raise Terminated()

    def finish(self, ok: bool) -> None:
        pass


@contextlib.contextmanager
def _sigterm_raises(state: dict):
    def on_sigterm(signum, frame):
        first = not state["terminated"]
        state["terminated"] = signum
        # once only, and not after the command returned: a second SIGTERM must not cut the
        # cleanup short, nor one in main()'s last lines escape as a traceback
        if first and state.get("armed", True):
            raise Terminated()

    previous = {}
    try:
        for signum in STOP_SIGNALS:
            previous[signum] = signal.signal(signum, on_sigterm)
    except ValueError:  # not the main thread (main() called from a thread): keep the defaults
        yield
        return
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _real(text: str) -> float:
    """argparse's ``type`` of a number option (the project's one grammar: ``literals``)."""
    from orchestrator.literals import argument, parse_real

    return argument(parse_real)(text)


def _integer(text: str) -> int:
    from orchestrator.literals import argument, parse_integer

    return argument(parse_integer)(text)


class _Parser(argparse.ArgumentParser):
    """argparse's parser, taking ``-1e300`` for a negative number as it takes ``-1.5``: its own
    pattern has no exponent, so ``--start-time -1e300`` was an error (only ``--start-time=-1e300``
    worked).  Subcommands' parsers are of the same class."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = __import__("re").compile(
            r"^-(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$")


class _Stdout:
    """Lines for stdout that must not turn a finished job into a failure: when stdout is full or
    closed (``> /dev/full``, ``| head -0``) after the result was written, the line is dropped and
    the command says so on stderr once, naming what it did write, and exits 0."""

    def __init__(self) -> None:
        self.failed: OSError | None = None

    def __call__(self, text: str) -> None:
        if self.failed is not None:
            return
        try:
            print(text, flush=True)
        except OSError as exc:
            self.failed = exc
            try:  # nothing more may reach the broken stream, not even at exit
                sys.stdout = open(os.devnull, "w")
            except OSError:
                pass

    def report(self, command: str, done: str) -> None:
        if self.failed is not None:
            print(f"dmservo {command}: {done}; stdout could not take the summary "
                  f"({self.failed.strerror or self.failed})", file=sys.stderr)


def _cmd_build(args: argparse.Namespace) -> int:
    from dmservo.build import build_all

    for path in build_all(Path(args.out_dir), stock_binary=args.stock_binary, only=args.fmu or None):
        print(path)
    return 0


def _setup_logging() -> None:
    import logging

    logging.basicConfig(level=logging.WARNING, format="dmservo %(levelname)s: %(message)s")


def _record_names(values: list[str] | None) -> list[str] | None:
    """``--record A.x,B.y --record C.z`` -> ["A.x", "B.y", "C.z"]; None when not given."""
    if not values:
        return None
    names = [n.strip() for v in values for n in v.split(",")]
    if not all(names):
        raise ValueError(f"--record {','.join(values)!r}: expected names separated by commas, e.g. plant.theta_m,controller.u")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"--record: {', '.join(twice)} named more than once; record each output once")
    return names


def _cmd_simulate(args: argparse.Namespace, state: dict | None = None) -> int:
    from orchestrator.observers import ProgressBar
    from orchestrator.system import parameter_report, simulate, simulate_fmu

    _setup_logging()
    source = Path(args.ssp)
    is_fmu = source.name.lower().endswith(".fmu")
    if args.output_file is not None and not args.output_file.strip():
        raise ValueError(f"--output-file {args.output_file!r}: expected a file name (leave it out for the default)")
    if args.input_file is not None and not is_fmu:
        raise ValueError(f"--input-file: only for a single FMU (an .fmu), not for the system {source}")
    if args.plot_output is not None and not args.plot:
        args.plot = True
    output = Path(args.output_file) if args.output_file is not None else Path("results") / f"{source.stem}.csv"
    if args.plot_output is not None:
        from dmservo.plot import FORMATS

        if Path(args.plot_output).suffix.lower().lstrip(".") not in FORMATS:
            raise ValueError(f"--plot-output {args.plot_output}: expected a file name ending in "
                             f"{', '.join('.' + f for f in FORMATS)}")
    if args.plot and output.exists() and not output.is_file():
        # the plot reads the result back: a device or FIFO would give nothing, or block
        raise ValueError(f"--plot: the result {output} is not a regular file, so it cannot be read back to plot")
    _check_outputs(args, source, output)
    observers = [_StopWhenTerminated(state)] if state is not None else []
    if not args.quiet:
        observers.append(ProgressBar(sys.stderr))
    common = dict(start_time=args.start_time, stop_time=args.stop_time, step_size=args.step_size,
                  parameters=args.param or [], output_interval=args.output_interval, output_file=output,
                  keep_in_memory=False, observers=observers, record=_record_names(args.record),
                  accept_flawed_fmu=args.accept_flawed_fmu)
    if is_fmu:
        if args.algorithm != "gauss-seidel":
            raise ValueError("--algorithm: a single FMU has no coupling to choose")
        result = simulate_fmu(source, input_file=args.input_file, **common)
    else:
        result = simulate(source, algorithm=args.algorithm, **common)
    say = _Stdout()
    if args.verbose:
        for line in parameter_report(result.parameters):
            say(f"  {line}")
    g = result.grid
    if result.end is not None:  # a legal end before the stop time: every row up to it is written
        print(f"dmservo simulate: {result.end}", file=sys.stderr)
    if not args.quiet:
        end = result.end.time if result.end is not None else g.stop_time
        say(f"{output}: {result.rows} rows x {len(result.columns) + 1} columns, t = {g.time(0)!r}..{end!r} s, "
            f"step {g.step_ns / 1e9!r} s, {result.algorithm} ({', '.join(result.order)}), {result.wall_time:.2f} s")
    written = None
    if args.plot:
        from dmservo.plot import plot_result

        units = {c.name: c.unit for c in result.columns if c.unit}
        written = plot_result(output, output=args.plot_output, units=units)
        if written is not None and not args.quiet:
            say(f"{written}: figure")
    say.report("simulate", f"the result {output} is written" + (f", the figure {written}" if written else ""))
    return 0


def _check_outputs(args: argparse.Namespace, source: Path, output: Path) -> None:
    """The result and the figure of ``simulate`` may replace neither an input nor each other."""
    from dmservo.plot import has_display
    from orchestrator.fileio import inputs_problem

    figure = None
    if args.plot:
        figure = Path(args.plot_output) if args.plot_output is not None else (
            None if has_display() else output.with_suffix(".png"))
    why = inputs_problem({"--output-file": output, "--plot-output" if args.plot_output else "the figure": figure},
                         {"SSP_OR_FMU": source, "--input-file": args.input_file})
    if why:
        raise ValueError(why)


def _cmd_plot(args: argparse.Namespace) -> int:
    from dmservo.plot import plot_result

    signals = [n.strip() for s in args.signals for n in s.split(",") if n.strip()]
    written = plot_result(args.result, signals, output=args.output, units_from=args.ssp or args.fmu)
    if written is not None:
        say = _Stdout()
        say(f"{written}: figure")
        say.report("plot", f"the figure {written} is written")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from orchestrator.errors import errors_of
    from orchestrator.system import path_problems

    problems = path_problems(Path(args.path), args.param or [], args.algorithm)
    for p in problems:
        print(p)
    n = len(errors_of(problems))
    print(f"{args.path}: {n} problem{'s' if n != 1 else ''}"
          + (f" ({len(problems) - n} warning{'s' if len(problems) - n != 1 else ''})" if len(problems) > n else ""),
          file=sys.stderr)
    return min(n, 100)  # exit statuses wrap at 256: cap so that a count never reads as success


def _system_path(text: str, build_dir: str) -> Path:
    """A file or folder as given, else a system of the catalogue: its SSP in BUILD_DIR/ssp."""
    from ssp.catalogue import SYSTEMS

    path = Path(text)
    if path.exists() or text not in SYSTEMS:
        return path
    from dmservo.build import ensure_built

    return ensure_built(Path(build_dir), lambda msg: print(msg, file=sys.stderr, flush=True))[text]


def _cmd_swap(args: argparse.Namespace) -> int:
    from orchestrator.swap import swap_component

    report = swap_component(_system_path(args.system, args.build_dir), args.component, Path(args.fmu),
                            Path(args.output_file))
    for line in report.lines():
        print(line)
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from orchestrator.errors import errors_of
    from orchestrator.parameter_listing import fmu_parameters, format_table, select, system_parameters

    source = _system_path(args.path, args.build_dir)
    listing = fmu_parameters if source.name.lower().endswith(".fmu") else system_parameters
    rows, problems = listing(source, args.param or [])
    rows, unmatched = select(rows, args.names)
    problems = errors_of(problems) + unmatched
    if problems:
        raise ValueError(f"{source}: " + "; ".join(str(p) for p in problems) if len(problems) == 1 else
                         f"{source}: {len(problems)} problems:\n" + "\n".join(f"  {p}" for p in problems))
    try:
        sys.stdout.write("".join(f"{line}\n" for line in format_table(rows)))
        sys.stdout.flush()
    except BrokenPipeError:  # `dmservo params ... | head`: the reader has all it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from dmservo.studies.paper import run_paper

    run_paper(Path(args.out_dir), Path(args.build_dir), progress=lambda msg: print(msg, flush=True))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from dmservo.studies.sweep import run_study
    from dmservo.studies.sweep.spec import build_spec

    _setup_logging()
    spec = build_spec(spec_file=args.spec, systems=args.system or (), samples=args.samples, seed=args.seed,
                      vary=args.vary or (), grid=args.grid or (), stop_time=args.stop_time, step_size=args.step_size,
                      algorithm=args.algorithm, divergence_bound=args.divergence_bound)
    extra = spec.extra
    output = args.output_file or extra.get("output_file") or "results/sweep.parquet"
    say = _Stdout()
    try:
        outcome = run_study(spec, output, workers=args.workers if args.workers is not None else extra.get("workers"),
                            scheduler=args.scheduler or extra.get("scheduler"), build_dir=Path(args.build_dir),
                            progress=not args.no_progress, plot_file=args.plot_file, plot=not args.no_plot,
                            log=say)
    except KeyboardInterrupt:  # outside the runs' loop (start-up, consolidation): the part files stay
        print(f"dmservo sweep: interrupted; rerun the same command to resume {output}", file=sys.stderr)
        return 130
    say.report("sweep", f"the table {output} is written")
    if outcome.signal:  # SIGTERM, SIGHUP, SIGQUIT during the runs: stopped as by Ctrl-C, with their status
        return 128 + outcome.signal
    return 130 if outcome.interrupted else 0


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dmservo", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build every FMU of the project into OUT_DIR/fmus")
    p.add_argument("--out-dir", default="build", help="build folder (default: build)")
    p.add_argument("--fmu", action="append", help="build only this FMU (model identifier); repeatable")
    p.add_argument(
        "--stock-binary",
        action="store_true",
        help="keep pythonfmu's own binary instead of the project's FMI wrapper (errors become fmi2Fatal)",
    )
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("simulate", help="run an SSP system (.ssp, folder or .ssd), or one FMU, with the project's master")
    p.add_argument("ssp", metavar="SSP_OR_FMU",
                   help="the system: an .ssp archive, its unpacked folder or a SystemStructure.ssd; or an .fmu alone")
    p.add_argument("--start-time", type=_real, metavar="T0", help="start time in s (default: the DefaultExperiment, else 0)")
    p.add_argument("--stop-time", type=_real, metavar="T", help="stop time in s (default: the DefaultExperiment)")
    p.add_argument("--step-size", type=_real, metavar="H",
                   help="base communication step in s (default: the SSD's osp:FixedStepAlgorithm baseStepSize; "
                        "an FMU's DefaultExperiment stepSize)")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="coupling: gauss-seidel (default; dependency order, no extra loop delay) or jacobi "
                        "(as fmpy's SSP runner and libcosim)")
    p.add_argument("--param", action="append", metavar="C.V=X",
                   help="set variable V of component C to X before initialization; beats the SSP's parameter set; "
                        "repeatable.  For an FMU: V=X (a parameter, or an input held at X)")
    p.add_argument("--input-file", metavar="IN.csv",
                   help="an FMU's inputs over time: time first, then inputs by name (as the cross-check's _in.csv); "
                        "interpolated as fmpy's simulate_fmu does")
    p.add_argument("--record", action="append", metavar="C.V,...",
                   help="record only these outputs (comma-separated, repeatable; default every output connector; "
                        "an FMU's by variable name)")
    p.add_argument("--output-interval", type=_real, metavar="DT",
                   help="record every DT s (a whole multiple of the step size; default: every step)")
    p.add_argument("--output-file", metavar="FILE",
                   help="result file, time first, columns component.variable (default: results/<name>.csv); "
                        "Parquet if it ends in .parquet or .pq (with units and the run's settings); "
                        "written only if the run succeeds")
    p.add_argument("--plot", action="store_true",
                   help="plot theta_ref, theta_m, e, u after the run (on the screen, else to the result's name .png)")
    p.add_argument("--plot-output", metavar="FIG.png", help="write the plot there (.png, .svg, .pdf); implies --plot")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary line")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="also list the parameter values set and their origin (every parameter: dmservo params)")
    p.add_argument("--accept-flawed-fmu", action="store_true",
                   help="run an FMU whose only errors are of checks that do not affect the run (dmservo validate marks "
                        "them), printing them as warnings")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("plot", help="plot signals of a result file (CSV or Parquet) against time")
    p.add_argument("result", metavar="RESULT", help="a result of dmservo simulate: .csv, .parquet or .pq")
    p.add_argument("signals", nargs="*", metavar="C.V",
                   help="columns to plot, one axis each (default: theta_ref, theta_m, e, u, those present)")
    p.add_argument("--output", metavar="FIG.png",
                   help="write the figure there (.png, .svg, .pdf); default the screen, or RESULT.png without a display")
    p.add_argument("--ssp", metavar="SSP", help="take the units of a CSV's columns from this system (a Parquet has its own)")
    p.add_argument("--fmu", metavar="FMU", help="take the units of a CSV's columns from this FMU (a single-FMU run)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("validate", help="check an FMU or an SSP; prints every problem, exits with their count")
    p.add_argument("path", metavar="PATH", help="an .fmu, an .ssp, an unpacked SSP folder or a SystemStructure.ssd")
    p.add_argument("--param", action="append", metavar="C.V=X", help="also check these values, as simulate takes them")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="check the system for this coupling, as simulate runs it (default gauss-seidel)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("swap", help="replace a component's FMU in a system, connected by variable names; "
                                    "validated, written to a new SSP")
    p.add_argument("system", metavar="SYSTEM", help="a system of the catalogue (e.g. sine_facac), an .ssp or its folder")
    p.add_argument("component", metavar="COMPONENT", help="the component to replace (e.g. controller)")
    p.add_argument("fmu", metavar="NEW.fmu", help="the FMU it runs instead")
    p.add_argument("-o", "--output-file", required=True, metavar="OUT.ssp", help="the new SSP (never one of the inputs)")
    p.add_argument("--build-dir", default="build", help="build folder of the catalogue's SSPs (default: build)")
    p.set_defaults(func=_cmd_swap)

    p = sub.add_parser("params", help="list every parameter of a system or an FMU: value, unit, origin, description")
    p.add_argument("path", metavar="SSP_OR_FMU", help="a system of the catalogue, an .ssp, its folder or .ssd, or an .fmu")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="only these: component.variable, a component, or a pattern such as 'plant.F_*'")
    p.add_argument("--param", action="append", metavar="C.V=X",
                   help="a value as dmservo simulate --param sets it (shown with its origin); repeatable")
    p.add_argument("--build-dir", default="build", help="build folder of the catalogue's SSPs (default: build)")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("paper", help="reproduce the paper's Figures 4-8, measure, and check its claims")
    p.add_argument("--out-dir", default="results/paper", help="where the CSVs, figures, metrics and report go")
    p.add_argument("--build-dir", default="build", help="build folder; FMUs and SSPs are built if missing")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("sweep", help="robustness study: many co-simulations with varied parameters, on Dask")
    p.add_argument("--system", action="append", metavar="NAME",
                   help="a system of ssp/ (e.g. sine_facac; built into BUILD_DIR if missing) or an .ssp path; repeatable")
    p.add_argument("--samples", type=_integer, metavar="N", help="random draws (required with --vary; default 1)")
    p.add_argument("--seed", type=_integer, metavar="S", help="seed of the draws (default 0)")
    p.add_argument("--vary", action="append", metavar="C.V=DIST",
                   help="uniform:LOW:HIGH | loguniform:LOW:HIGH | normal:MEAN:STD | choice:V1,V2,...; repeatable")
    p.add_argument("--grid", action="append", metavar="C.V=V1,V2,...",
                   help="every value for every sample (Cartesian product of the grids); repeatable")
    p.add_argument("--spec", metavar="STUDY.toml", help="a study file with the same content; options beat it")
    p.add_argument("--workers", type=_integer, metavar="W", help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at ADDRESS (tcp://host:8786)")
    p.add_argument("--output-file", metavar="FILE.parquet",
                   help="the table (default results/sweep.parquet); rerunning resumes it")
    p.add_argument("--stop-time", type=_real, metavar="T", help="stop time in s (default: the SSP's)")
    p.add_argument("--step-size", type=_real, metavar="H", help="base communication step in s (default: the SSP's)")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), help="coupling (default gauss-seidel)")
    p.add_argument("--divergence-bound", type=_real, metavar="RAD",
                   help="a run whose |theta_m - theta_ref| exceeds RAD is 'diverged' (default 10)")
    p.add_argument("--build-dir", default="build", help="build folder of the SSPs (default: build)")
    p.add_argument("--plot-file", metavar="FILE.png", help="box plots (default: the output file with .png)")
    p.add_argument("--no-plot", action="store_true", help="no plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    for name, (_, text) in TOOLS.items():  # their own options: `dmservo NAME --help`
        sub.add_parser(name, help=text, add_help=False)
    return parser


#: the studies' and the build's own tools, each with its own options, run as ``dmservo NAME ARGS``
TOOLS = {
    "ts-study": ("dmservo.studies.ts_study", "the sample period study and the controller's decision tables"),
    "claim-shares": ("dmservo.studies.claim_shares", "in how many sweep plants FACAC beats ACAC, per metric"),
    "container": ("dmservo.build.container", "the paper's loop as one FMU container (fmucontainer)"),
}


def _run_tool(name: str, argv: list[str]) -> int:
    import importlib

    try:
        return importlib.import_module(TOOLS[name][0]).main(argv)
    except (ValueError, RuntimeError, OSError) as exc:  # as the other commands: one line, no traceback
        print(f"dmservo {name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"dmservo {name}: interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in TOOLS:
        return _run_tool(argv[0], argv[1:])
    args = make_parser().parse_args(argv)
    # SIGTERM (SIGHUP, SIGQUIT) stops a command as an exception, not by killing the process on the
    # spot: what it made is cleaned up.  The sweep's runs loop handles them itself, as Ctrl-C.
    state = {"terminated": False}
    with _sigterm_raises(state):
        status = None
        try:
            try:
                status = args.func(args, state) if args.func is _cmd_simulate else args.func(args)
            except (ValueError, RuntimeError, OSError) as exc:
                # SIGTERM inside an FMU's Python code surfaces as that FMU's failure: it is still SIGTERM
                if not state["terminated"]:
                    print(f"dmservo {args.command}: error: {exc}", file=sys.stderr)
                    status = 1
        except Terminated:
            pass
        except KeyboardInterrupt:  # the user's Ctrl-C, also when it came inside an FMU: not a failure
            print(f"dmservo {args.command}: interrupted", file=sys.stderr)
            return 130
        state["armed"] = False
        if state["terminated"]:
            signum = state["terminated"]
            kept = ("the part files are kept: rerun the same command to resume" if args.command == "sweep"
                    else "no partial result written")
            print(f"dmservo {args.command}: terminated ({signal.Signals(signum).name}); temporary files removed, "
                  f"{kept}", file=sys.stderr)
            return 128 + signum
        return status


if __name__ == "__main__":
    sys.exit(main())
