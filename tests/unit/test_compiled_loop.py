"""The master's compiled loop (orchestrator/steploop.c) against the Python loop, its reference.

The components are FMI 2.0 binaries made of ctypes callbacks (tests/callback_fmus.py), called
through their function addresses by both loops: every FMI call, with its arguments, every row and
every error must be the same, under Jacobi and Gauss-Seidel, with decimation, held, continuous
and feedthrough outputs, Integer and Boolean values, output intervals, a shorter last step, a
component that ends the run, each call failing, and a Ctrl-C in a long run.
"""
from __future__ import annotations

import _thread
import math
import random
import threading
import time

import numpy as np
import pytest

from callback_fmus import CallbackBinary, CallbackFmu, c_speed_binary
from orchestrator import GAUSS_SEIDEL, JACOBI, Master, SimulationError, algorithms, compiled
from orchestrator.errors import DISCARD, ERROR, FATAL, WARNING

pytestmark = pytest.mark.skipif(compiled.load() is None, reason="no C compiler: the master steps in Python")

ALGORITHMS = (GAUSS_SEIDEL, JACOBI)


def _system(log, fail=None, ends_at=None, on_step=None):
    """A sampled loop in miniature: a source, a controller with held (Real, Integer, Boolean) and
    continuous outputs, a plant with Integer and Boolean inputs, and a gain of direct feedthrough
    between the plant and the controller.  ``fail``/``ends_at``/``on_step``: {component: ...}."""
    fail, ends_at, on_step = fail or {}, ends_at or {}, on_step or {}

    def source(v, t, h):
        v["r"] = math.sin(3.0 * (t + h)) + 0.25
        v["n"] += 1

    def controller(v, t, h):
        v["k"] += 1
        v["u"] = 4.0 * (v["r"] - v["y"]) + 0.5 * v["z"]
        v["sat"] = abs(v["u"]) > 1.0
        v["e"] = v["r"] - v["y"] + h

    def plant(v, t, h):
        drive = v["u"] * (0.5 if v["sat"] else 1.0) + 1e-3 * v["k"]
        v["w"] += h * (drive - v["w"])
        v["y"] += h * v["w"]
        v["count"] = v["k"] * 2 + (1 if v["sat"] else 0)

    def binary(name, variables, step, through=None):
        return CallbackBinary(name, variables, step, through, log, fail.get(name), ends_at.get(name),
                              on_step.get(name))

    return [
        binary("source", [("r", "Real", "output", "continuous", 0.25), ("n", "Integer", "output", "discrete", 0)],
               source),
        binary("controller", [("r", "Real", "input", "continuous", 0.0), ("y", "Real", "input", "continuous", 0.0),
                              ("z", "Real", "input", "continuous", 0.0),
                              ("u", "Real", "output", "discrete", 0.0), ("k", "Integer", "output", "discrete", 0),
                              ("sat", "Boolean", "output", "discrete", False),
                              ("e", "Real", "output", "continuous", 0.0)], controller),
        binary("plant", [("u", "Real", "input", "continuous", 0.0), ("k", "Integer", "input", "discrete", 0),
                         ("sat", "Boolean", "input", "discrete", False),
                         ("y", "Real", "output", "continuous", 0.0), ("w", "Real", "output", "continuous", 0.0),
                         ("count", "Integer", "output", "discrete", 0)], plant),
        binary("gain", [("x", "Real", "input", "continuous", 0.0), ("z", "Real", "output", "continuous", 0.0, ("x",))],
               None, through={"z": lambda v: 3.0 * v["x"]}),
    ]


LINKS = [("source.r", "controller.r"), ("plant.y", "controller.y"), ("gain.z", "controller.z"),
         ("controller.u", "plant.u"), ("controller.k", "plant.k"), ("controller.sat", "plant.sat"),
         ("plant.y", "gain.x")]


class RowLog:
    """A user's observer without record_rows: the master gives it every row through record()."""

    def __init__(self):
        self.rows = []

    def start(self, columns, n_rows):
        self.columns = [c.name for c in columns]

    def record(self, time, values):
        self.rows.append((time, list(values), [type(v) for v in values]))

    def finish(self, ok):
        self.ok = ok


def _run(loop, tmp_path, *, algorithm=GAUSS_SEIDEL, hosts_python=False, links=LINKS, system=None, **kwargs):
    """(result or the exception, the FMI call log, the RowLog, the binaries) of one run."""
    log: list = []
    options = {k: kwargs.pop(k) for k in ("fail", "ends_at", "on_step") if k in kwargs}
    binaries = (system or _system)(log, **options)
    folder = tmp_path / (loop or "default")
    folder.mkdir(exist_ok=True)
    components = [CallbackFmu(b, folder, hosts_python) for b in binaries]
    rows = RowLog()
    settings = dict(start_time=0.25, stop_time=0.25 + 60 * 0.01, step_size=0.01)
    settings.update(kwargs)
    master = Master(components, links, algorithm=algorithm, observers=[rows], loop=loop, **settings)
    try:
        result = master.run()
    except (SimulationError, KeyboardInterrupt) as exc:
        result = exc
    return result, log, rows, binaries


def _same_runs(tmp_path, **kwargs):
    fast = _run("compiled", tmp_path, **kwargs)
    slow = _run("python", tmp_path, **kwargs)
    (a, log_a, rows_a, _), (b, log_b, rows_b, _) = fast, slow
    assert log_a == log_b  # every FMI call, in order, with the same arguments
    assert rows_a.rows == rows_b.rows  # the same rows, with the same Python types
    if isinstance(b, Exception):
        assert type(a) is type(b) and str(a) == str(b)
        if isinstance(b, SimulationError):
            assert (a.component, a.time, a.function, a.status, a.phase) == (b.component, b.time, b.function,
                                                                             b.status, b.phase)
    else:
        assert (a.loop, b.loop) == ("compiled", "python")
        assert a.data.dtype == b.data.dtype and np.array_equal(a.data, b.data)
        assert (a.rows, a.end, a.order) == (b.rows, b.end, b.order)
    return fast, slow


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("decimation", [None, {"controller": 3, "plant": 2}], ids=["every-step", "decimated"])
@pytest.mark.parametrize("interval", [None, 0.03], ids=["every-row", "every-3rd-row"])
def test_both_loops_make_the_same_calls_and_rows(tmp_path, algorithm, decimation, interval):
    (result, log, rows, _), _ = _same_runs(tmp_path, algorithm=algorithm, decimation=decimation,
                                           output_interval=interval)
    assert result.rows == (61 if interval is None else 21) == len(rows.rows)
    assert sum(1 for c in log if c[1] == "fmi2DoStep" and c[0] == "controller") == (60 if decimation is None else 20)
    assert {t for _, _, types in rows.rows for t in types} == {float, int, bool}
    gain = [c[1][4:] for c in log if c[0] == "gain"]
    steps = gain[gain.index("DoStep") - (2 if algorithm == GAUSS_SEIDEL else 1):]
    # Gauss-Seidel reads the gain's feedthrough after its input is set, before its step
    per_step = ["SetReal", "GetReal", "DoStep", "GetReal"] if algorithm == GAUSS_SEIDEL else ["SetReal", "DoStep", "GetReal"]
    assert steps == per_step * 60


@pytest.mark.parametrize("hosts_python", [False, True], ids=["gil-released", "gil-held"])
def test_the_gil_held_or_released_gives_the_same_run(tmp_path, hosts_python):
    _same_runs(tmp_path, hosts_python=hosts_python, decimation={"controller": 2})


def test_a_shorter_last_step_and_an_odd_start(tmp_path):
    (result, log, _, _), _ = _same_runs(tmp_path, start_time=-0.123, stop_time=0.4561, step_size=0.01,
                                        partial_last_step=True)
    t, h = [c[2] for c in log if c[0] == "plant" and c[1] == "fmi2DoStep"][-1]
    assert t + h == 0.4561 and result.data["time"][-1] == 0.4561


def test_grids_of_large_times_are_stepped_as_python_divides(tmp_path):
    start = 2.0 ** 53 / 1e9 * 3  # ns beyond 2**53: not exact in a double
    _same_runs(tmp_path, start_time=round(start, 3), stop_time=round(start, 3) + 0.05, step_size=0.001)


def test_time_in_seconds_is_pythons_true_division():
    module = compiled.load()
    rng = random.Random(7)
    values = [0, 1, -1, 2 ** 53, 2 ** 53 + 1, -(2 ** 53) - 3, 2 ** 62 - 1, -(2 ** 62) + 1, 999_999_999, 10 ** 18 + 1]
    values += [rng.randrange(-(2 ** 62), 2 ** 62) >> rng.randrange(0, 62) for _ in range(20000)]
    for ns in values:
        assert module.ns_to_s(ns) == ns / 1_000_000_000, ns


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("component, function", [
    ("plant", "fmi2DoStep"), ("controller", "fmi2DoStep"), ("plant", "fmi2SetReal"), ("plant", "fmi2SetInteger"),
    ("plant", "fmi2SetBoolean"), ("controller", "fmi2GetReal"), ("controller", "fmi2GetInteger"),
    ("controller", "fmi2GetBoolean"), ("gain", "fmi2GetReal")])
@pytest.mark.parametrize("status", [DISCARD, ERROR, FATAL])
def test_a_failed_call_stops_both_loops_alike(tmp_path, algorithm, component, function, status):
    # call 9 of a function: within the steps (initialization makes a few calls of each)
    (error, log, rows, binaries), _ = _same_runs(tmp_path, algorithm=algorithm, fail={component: {(function, 9): status}},
                                                 decimation={"controller": 2})
    assert isinstance(error, SimulationError) and (error.component, error.function, error.status) == (
        component, function, status)
    assert error.phase in ("step", "initialization")


def test_a_warning_is_a_success_in_both_loops(tmp_path):
    (result, _, _, _), _ = _same_runs(tmp_path, fail={"plant": {("fmi2DoStep", 5): WARNING, ("fmi2GetReal", 7): WARNING}})
    assert result.rows == 61


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("at", [0.4, 0.4049], ids=["on-a-point", "within-a-step"])
def test_a_component_that_ends_the_run_ends_both_loops_alike(tmp_path, algorithm, at):
    (result, _, _, _), _ = _same_runs(tmp_path, algorithm=algorithm, ends_at={"plant": at})
    assert result.end is not None and result.end.component == "plant" and result.data["time"][-1] <= 0.41


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_real_into_an_integer_input_is_refused_before_any_step(tmp_path, loop):
    # why the compiled loop, which passes values as doubles, never sees one
    links = [link for link in LINKS if link != ("controller.k", "plant.k")] + [("controller.e", "plant.k")]
    result, log, _, _ = _run(loop, tmp_path, links=links)
    assert isinstance(result, SimulationError) and (result.function, result.status, result.phase) == (
        "fmi2SetInteger", FATAL, "initialization")
    assert not any(c[1] == "fmi2DoStep" for c in log)


def test_a_string_keeps_the_python_loop(tmp_path):
    def with_a_string(log):
        return [CallbackBinary("s", [("y", "Real", "output", "continuous", 0.0),
                                     ("label", "String", "output", "discrete", "x")], None, None, log)]
    result, _, _, _ = _run(None, tmp_path, links=[], system=with_a_string)
    assert result.loop == "python"
    result, _, _, _ = _run(None, tmp_path, links=[], system=with_a_string, record=["s.y"])
    assert result.loop == "compiled"  # a String that is neither exchanged nor recorded


def test_the_environment_can_ask_for_the_python_loop(tmp_path, monkeypatch):
    monkeypatch.setenv("DMSERVO_MASTER_LOOP", "python")
    assert _run(None, tmp_path)[0].loop == "python"
    monkeypatch.setenv("DMSERVO_MASTER_LOOP", "compiled")
    assert _run(None, tmp_path)[0].loop == "compiled"
    monkeypatch.setenv("DMSERVO_MASTER_LOOP", "pyton")
    with pytest.raises(ValueError, match="DMSERVO_MASTER_LOOP='pyton': expected 'compiled'"):
        _run(None, tmp_path)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_timing_counts_the_same_calls(tmp_path, algorithm):
    (a, _, _, _), (b, _, _, _) = _same_runs(tmp_path, algorithm=algorithm, timing=True, decimation={"controller": 3})
    assert a.timing.calls.calls == b.timing.calls.calls == {"source": 60, "controller": 20, "plant": 60, "gain": 60}
    for times in (a.timing.calls.do_step, a.timing.calls.get_outputs):
        assert all(v > 0 for v in times.values())
    assert a.timing.calls.set_inputs["source"] == 0 and a.timing.calls.set_inputs["plant"] > 0
    assert 0 <= a.timing.outside_do_step() <= 1 and a.timing.calls.clock_cost > 0


def test_rows_reach_the_array_and_the_files_in_blocks_as_they_would_one_by_one(tmp_path):
    import pyarrow.parquet as pq

    from orchestrator.observers import CsvWriter, ParquetWriter

    out = {}
    for loop in ("compiled", "python"):
        files = [CsvWriter(tmp_path / f"{loop}.csv"), ParquetWriter(tmp_path / f"{loop}.parquet")]
        log: list = []
        folder = tmp_path / (loop or "default")
        folder.mkdir()
        components = [CallbackFmu(b, folder) for b in _system(log)]
        # more steps than a block of rows, so that the blocks are refilled
        result = Master(components, LINKS, stop_time=5000 * 0.001, step_size=0.001, observers=files, loop=loop).run()
        assert result.loop == loop
        out[loop] = result
    assert (tmp_path / "compiled.csv").read_bytes() == (tmp_path / "python.csv").read_bytes()
    assert pq.read_table(tmp_path / "compiled.parquet").equals(pq.read_table(tmp_path / "python.parquet"))
    assert np.array_equal(out["compiled"].data, out["python"].data)


class FirstBlock:
    """An observer that calls ``then()`` when the first block of rows after the first row arrives
    (the compiled loop is running), and counts the rows."""

    def __init__(self, then):
        self.then, self.rows = then, 0

    def start(self, columns, n_rows):
        self.total = n_rows

    def record(self, time, values):
        self.rows += 1

    def record_rows(self, rows):
        if self.rows == 1:
            self.then()
        self.rows += len(rows)

    def finish(self, ok):
        pass


ROWS = 64  # per block in these runs: a block of 3.2 million steps, some 0.5 s of the loop alone


def _spin(tmp_path, monkeypatch, observer, hosts_python=False):
    """A run of three blocks of steps of C code, each in one call of the loop."""
    monkeypatch.setattr(algorithms, "CHUNK_STEPS", 10 ** 12)  # no return to Python but for a full block
    monkeypatch.setattr(algorithms, "CHUNK_ROWS", ROWS)
    component = CallbackFmu(c_speed_binary(), tmp_path, hosts_python)
    return Master([component], [], stop_time=3 * ROWS * 50.0, step_size=0.001, output_interval=50.0,
                  observers=[observer], loop="compiled", keep_in_memory=False)


def test_ctrl_c_stops_a_long_compiled_loop_between_two_steps(tmp_path, monkeypatch, sigint_handled):
    threads = []

    def interrupt_soon():
        threads.append(threading.Timer(0.05, _thread.interrupt_main))  # what the SIGINT handler does
        threads[0].start()
    observer = FirstBlock(interrupt_soon)
    with pytest.raises(KeyboardInterrupt):
        _spin(tmp_path, monkeypatch, observer).run()
    threads[0].join()
    # stopped within the second block, and its rows up to there recorded
    assert 1 + ROWS <= observer.rows < 1 + 2 * ROWS


def test_other_threads_run_during_a_long_compiled_loop_that_keeps_the_gil(tmp_path, monkeypatch):
    ticks, stop = [], threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(observer.rows)
            time.sleep(0.001)
    observer = FirstBlock(lambda: threading.Thread(target=count, daemon=True).start())
    try:
        _spin(tmp_path, monkeypatch, observer, hosts_python=True).run()  # every call with the GIL held
    finally:
        stop.set()
    assert observer.rows == observer.total
    # the thread ran while the second block was being stepped (in C, without a return to Python)
    assert ticks.count(1 + ROWS) >= 5


def test_the_progress_bar_follows_the_compiled_loop(tmp_path, monkeypatch):
    import io

    from orchestrator.observers import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    class Watched(ProgressBar):
        shown: list = []

        def record_rows(self, rows):
            super().record_rows(rows)
            self.shown.append(round(self.bar.n, 9) if self.bar is not None else None)
    monkeypatch.setattr(algorithms, "CHUNK_STEPS", 200)  # blocks of rows, as a long run has them
    terminal = Terminal()
    log: list = []
    components = [CallbackFmu(b, tmp_path) for b in _system(log)]
    result = Master(components, LINKS, stop_time=2.0, step_size=0.001, loop="compiled",
                    observers=[Watched(terminal, delay=0.0)]).run()
    assert result.loop == "compiled"
    assert "simulated" in terminal.getvalue() and "2.000 s" in terminal.getvalue()
    # the bar moved block after block (about 500 updates a run: at each block's last row), to the end
    assert Watched.shown == [round(0.2 * k, 9) for k in range(1, 11)]
