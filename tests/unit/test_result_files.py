"""Result files and the run's observers without FMUs: the CSV text is what csv.writer
wrote before, byte for byte; the Parquet file holds the same numbers bit for bit, with units and
metadata; the progress bar appears only on a terminal; inputs of a single FMU run follow fmpy."""
from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from fakes import clock, gain
from orchestrator.inputs import SignalSource, read_signals
from orchestrator.master import Master
from orchestrator.modeldescription import VariableInfo
from orchestrator.observers import (
    BLOCK_ROWS,
    Column,
    CsvWriter,
    ParquetWriter,
    ProgressBar,
    format_csv_rows,
    format_mixed_rows,
    result_writer,
)


def csv_writer_text(block: np.ndarray) -> bytes:
    """What the row-by-row writer (before the block writer) wrote for these rows: csv.writer, repr of every float."""
    f = io.StringIO(newline="")
    w = csv.writer(f)
    for row in block.tolist():
        w.writerow(row)
    return f.getvalue().encode()


def random_block(rng, n: int, wide: bool) -> np.ndarray:
    exponents = rng.integers(-330, 310, (n, 10)) if wide else rng.integers(-12, 18, (n, 10))
    with np.errstate(all="ignore"):
        a = rng.standard_normal((n, 10)) * 10.0 ** exponents.astype(float)
        a[:, 1] = np.round(a[:, 1], 3)  # short decimals: 0.125, 12.0
        a[:, 2] = rng.integers(-10 ** 6, 10 ** 6, n) * 10.0 ** rng.integers(-12, 20, n).astype(float)
    a[~np.isfinite(a)] = 1.5
    a[:7, 3] = [0.0, -0.0, 1e-4, 1e-5, 1e-9, 1e16, 9999999999999998.0]
    return a


@pytest.mark.parametrize("wide", [False, True])
def test_csv_rows_are_byte_identical_to_csv_writer_over_the_whole_exponent_range(wide):
    rng = np.random.default_rng(14)
    for _ in range(10):
        a = random_block(rng, 2000, wide)
        assert format_csv_rows(a) == csv_writer_text(a)


def test_csv_rows_with_a_few_small_values_and_with_non_finite_ones_are_byte_identical():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((3000, 6))  # no value in the band where orjson's notation differs
    assert format_csv_rows(a) == csv_writer_text(a)
    a[[5, 700, 2999], 2] = [3e-5, -1.25e-7, 4e-9]  # a few: those rows go through repr
    assert format_csv_rows(a) == csv_writer_text(a)
    a[10, 1], a[11, 4], a[12, 0] = math.nan, math.inf, -math.inf  # orjson would write null
    assert format_csv_rows(a) == csv_writer_text(a)


def mixed_block(rng, n: int) -> np.ndarray:
    """Reals over the whole exponent range beside Integers (to the int32 limits) and Booleans,
    as the controller's n_samples and saturated sit among the Reals of a result."""
    reals = random_block(rng, n, wide=True)
    dtype = [("time", np.float64), ("a", np.float64), ("n", np.int32), ("b", np.bool_), ("c", np.float64),
             ("m", np.int32)]
    block = np.zeros(n, dtype=dtype)
    block["time"], block["a"], block["c"] = reals[:, 0], reals[:, 2], reals[:, 3]
    block["n"] = rng.integers(-2 ** 31, 2 ** 31, n, dtype=np.int64).astype(np.int32)
    block["n"][:2] = [-2 ** 31, 2 ** 31 - 1]
    block["b"] = rng.integers(0, 2, n).astype(bool)
    block["m"] = rng.integers(0, 10_000, n)
    return block


def csv_writer_text_01(block: np.ndarray) -> bytes:
    """csv.writer's text with Booleans as 0/1 (the CSV's convention for them)."""
    bools = [i for i, name in enumerate(block.dtype.names) if block.dtype[name] == np.bool_]
    rows = []
    for row in block.tolist():
        row = list(row)
        for i in bools:
            row[i] = int(row[i])
        rows.append(row)
    f = io.StringIO(newline="")
    csv.writer(f).writerows(rows)
    return f.getvalue().encode()


def test_rows_with_integer_and_boolean_columns_are_csv_writers_with_booleans_as_0_1():
    rng = np.random.default_rng(12)
    for _ in range(5):
        block = mixed_block(rng, 2000)
        assert format_mixed_rows(block) == csv_writer_text_01(block)
    block["a"][3] = math.nan  # orjson would write null: the caller's csv.writer path takes it
    assert format_mixed_rows(block) is None


def test_a_run_with_integer_and_boolean_outputs_writes_the_csv_text_of_csv_writer(tmp_path):
    from orchestrator.observers import _Blocks

    columns = [Column("x.a", "Real"), Column("x.n", "Integer"), Column("x.b", "Boolean")]
    written = []
    blocks = _Blocks(columns, lambda block, floats: written.append((block.copy(), floats)), rows=7)
    for k in range(20):
        blocks.add(k * 0.5, (k / 3.0, k - 10, k % 3 == 0))
    blocks.flush()
    got = np.concatenate([b for b, _ in written])
    assert all(f is None for _, f in written)  # not all Reals: no float view
    assert got["x.n"].tolist() == [k - 10 for k in range(20)]
    assert got["x.b"].tolist() == [k % 3 == 0 for k in range(20)]
    assert got["x.a"].tolist() == [k / 3.0 for k in range(20)]
    out = tmp_path / "r.csv"
    w = CsvWriter(out)
    w.start(columns, 20)
    for row in got.tolist():
        w.record(row[0], row[1:])
    w.finish(True)
    header = b"time,x.a,x.n,x.b\r\n"
    assert out.read_bytes() == header + csv_writer_text_01(got)


def two_fakes():
    src = clock("src")  # y = t
    g = gain("g", k=0.1)  # y = 0.1 u: decimals that need all 17 digits
    return [src, g], [("src.y", "g.u")]


def run(observers, stop=1.0, step=0.001, **kw):
    components, links = two_fakes()
    return Master(components, links, stop_time=stop, step_size=step, observers=observers, **kw).run()


def test_the_csv_of_a_run_longer_than_a_block_is_what_csv_writer_wrote(tmp_path):
    out = tmp_path / "r.csv"
    stop = (2 * BLOCK_ROWS + 17) * 0.001
    r = run([CsvWriter(out)], stop=stop)
    expected = io.StringIO(newline="")
    w = csv.writer(expected)
    w.writerow(["time"] + [c.name for c in r.columns])
    for row in r.data.tolist():
        w.writerow(row)
    assert out.read_bytes() == expected.getvalue().encode()
    assert r.rows == 2 * BLOCK_ROWS + 18


def test_parquet_holds_the_csv_numbers_bit_for_bit_with_units_and_metadata(tmp_path):
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    pw = result_writer(tmp_path / "r.parquet")
    assert isinstance(pw, ParquetWriter) and isinstance(result_writer(tmp_path / "r.csv"), CsvWriter)
    pw.metadata["algorithm"] = "gauss-seidel"
    r = run([CsvWriter(tmp_path / "r.csv"), pw], stop=0.5)
    table = pq.read_table(tmp_path / "r.parquet")
    from_csv = pacsv.read_csv(tmp_path / "r.csv")
    assert table.column_names == from_csv.column_names == ["time"] + [c.name for c in r.columns]
    for name in table.column_names:
        a = table.column(name).to_numpy()
        b = from_csv.column(name).to_numpy()
        assert a.dtype == np.float64 and np.array_equal(a.view(np.int64), b.view(np.int64)), name
        assert np.array_equal(a.view(np.int64), r.data[name].view(np.int64)), name
    meta = json.loads(table.schema.metadata[b"dmservo"])
    assert meta["algorithm"] == "gauss-seidel" and meta["units"]["time"] == "s"


def test_to_pandas_is_the_data_with_units():
    pd = pytest.importorskip("pandas")
    r = run([], stop=0.1)
    df = r.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == ["time"] + [c.name for c in r.columns]
    assert np.array_equal(df["g.y"].to_numpy(), r.data["g.y"])
    r2 = run([], stop=0.1, keep_in_memory=False)
    with pytest.raises(ValueError, match="no rows in memory"):
        r2.to_pandas()


def test_a_failed_run_writes_no_parquet_file(tmp_path):
    from fakes import Fake

    bad = Fake("bad", outputs={"y": 0.0}, fail=lambda t: 3 if t >= 0.05 else None)
    out = tmp_path / "r.parquet"
    with pytest.raises(RuntimeError):
        Master([bad], [], stop_time=0.1, step_size=0.01, observers=[ParquetWriter(out)]).run()
    assert not out.exists() and not list(tmp_path.iterdir())


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_bar_shows_on_a_terminal_only():
    on, off = Terminal(), io.StringIO()
    run([ProgressBar(on, delay=0.0), ProgressBar(off, delay=0.0)], stop=2.0)
    assert "simulated" in on.getvalue() and "2.000 s" in on.getvalue(), on.getvalue()
    assert off.getvalue() == ""


def test_inputs_follow_fmpy_rows_at_t_jumps_and_interpolation():
    u = VariableInfo("u", 0, "Real", "input", "continuous")
    k = VariableInfo("k", 1, "Integer", "input", "discrete")
    times = np.array([0.0, 1.0, 1.0, 2.0])
    src = SignalSource("input", times, {"u": np.array([0.0, 1.0, 5.0, 7.0]), "k": np.array([1, 2, 3, 4.0])},
                       {"u": u, "k": k})
    assert src.value("u", -1.0) == 0.0 and src.value("u", 0.5) == 0.5
    assert src.value("u", 1.0) == 5.0 and src.value("k", 1.0) == 3  # two rows at t: the later
    assert src.value("u", 1.5) == 6.0 and src.value("k", 1.5) == 3  # Real interpolated, Integer held
    assert src.value("u", 9.0) == 7.0


def test_a_bad_input_file_is_one_error_naming_file_and_line(tmp_path):
    inputs = {"u": VariableInfo("u", 0, "Real", "input", "continuous")}
    f = tmp_path / "in.csv"
    for text, fragment in [("", "empty"), ("t,u\n0,1\n", "must be 'time'"), ("time,v\n0,1\n", "'v' is no input"),
                           ("time,u\n0,1\n1,x\n", "in.csv:3: expected numbers"),
                           ("time,u\n1,1\n0,2\n", "in.csv:3: time 0.0 is before")]:
        f.write_text(text)
        with pytest.raises(ValueError, match=fragment):
            read_signals(f, inputs)


def test_without_orjson_the_csv_text_is_the_same(monkeypatch):
    from orchestrator import observers

    a = random_block(np.random.default_rng(5), 500, wide=False)
    monkeypatch.setattr(observers, "orjson", None)
    assert format_csv_rows(a) == csv_writer_text(a)


def test_the_progress_bar_shows_on_a_terminal_that_reports_no_size():
    # a fresh pty has 0 rows and 0 columns (as under `script`, in CI): tqdm hid its bar there
    import os
    import pty

    master_fd, slave_fd = pty.openpty()
    try:
        with open(slave_fd, "w", closefd=False) as terminal:
            run([ProgressBar(terminal, delay=0.0)], stop=2.0)
            terminal.flush()
        os.set_blocking(master_fd, False)
        out = b""
        while True:
            try:
                chunk = os.read(master_fd, 65536)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            out += chunk
    finally:
        os.close(slave_fd)
        os.close(master_fd)
    assert b"simulated" in out and b"2.000 s" in out, out[-300:]
