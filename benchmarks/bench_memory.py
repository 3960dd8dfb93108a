"""Memory of a long run: one simulated hour of ``sine_facac`` with an output interval.

This master, Gauss-Seidel at h = 10 ms (= Ts; 360 000 steps of the three FMUs), one row a second
kept in memory and streamed to a CSV file.  An observer reads the process's resident set size
(``/proc/self/statm``) at every row, into a preallocated array, so that the probe itself
allocates nothing that stays.  Flat means: what the process holds after the first minutes does not
grow with the simulated time.  (``tests/integration/test_master_fmus.py`` checks the same with tracemalloc on
a smaller system.)

Run:  python benchmarks/bench_memory.py [--stop-time 3600] [--build-dir DIR] [--json]
"""
from __future__ import annotations

import argparse
import array
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import build  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")


class RssProbe:
    """Records the resident set size (bytes) at every row."""

    def __init__(self, n_rows: int):
        self.rss = array.array("q", [0] * n_rows)
        self.rows = 0
        self._fd = os.open("/proc/self/statm", os.O_RDONLY)

    def start(self, columns, n_rows):
        pass

    def record(self, t, values):
        if self.rows < len(self.rss):
            self.rss[self.rows] = int(os.pread(self._fd, 64, 0).split()[1]) * PAGE
        self.rows += 1

    def finish(self, ok):
        os.close(self._fd)


def measure(build_dir: Path, stop_time: float = 3600.0, step: float = 0.01, interval: float = 1.0) -> dict:
    from orchestrator import simulate

    ssp = build_dir / "ssp" / "sine_facac.ssp"
    n_rows = int(round(stop_time / interval)) + 1
    probe = RssProbe(n_rows)
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_memory_") as tmp:
        out = Path(tmp) / "hour.csv"
        t0 = time.perf_counter()
        r = simulate(ssp, stop_time=stop_time, step_size=step, output_interval=interval, output_file=out,
                     observers=[probe])
        wall = time.perf_counter() - t0
        csv_rows = sum(1 for _ in out.open()) - 1
    rss = list(probe.rss[: probe.rows])
    minute = int(round(60 / interval))
    after = rss[min(5 * minute, len(rss) - 1):]
    return {
        "stop_time": stop_time, "step": step, "interval": interval, "steps": r.grid.n_steps, "rows": probe.rows,
        "csv_rows": csv_rows, "array_rows": len(r.data), "wall": wall,
        "rss_first_row": rss[0], "rss_1min": rss[min(minute, len(rss) - 1)], "rss_5min": after[0],
        "rss_end": rss[-1], "rss_max_after_5min": max(after), "rss_min_after_5min": min(after),
    }


def table(m: dict) -> list[str]:
    mb = lambda b: f"{b / 2**20:.1f}"  # noqa: E731
    growth = m["rss_end"] - m["rss_5min"]
    return [
        f"{m['stop_time']:g} s of `sine_facac`, Gauss-Seidel, h = {m['step'] * 1e3:g} ms ({m['steps']} steps), "
        f"output interval {m['interval']:g} s: {m['array_rows']} rows in memory and {m['csv_rows']} in the CSV; "
        f"{m['wall']:.1f} s wall ({m['stop_time'] / m['wall']:.0f}x real time). Resident set size of the process:",
        "",
        "| first row | after 1 min | after 5 min | at the end | max - min after 5 min | end - 5 min |",
        "|---|---|---|---|---|---|",
        f"| {mb(m['rss_first_row'])} MB | {mb(m['rss_1min'])} MB | {mb(m['rss_5min'])} MB | {mb(m['rss_end'])} MB "
        f"| {(m['rss_max_after_5min'] - m['rss_min_after_5min']) / 1024:.0f} kB | {growth / 1024:+.0f} kB |",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop-time", type=float, default=3600.0)
    ap.add_argument("--build-dir", type=Path, help="built FMUs and SSPs (default: build into a temporary folder)")
    ap.add_argument("--json", action="store_true", help="print the measurement as JSON (for benchmarks/run.py)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="dmservo_bench_build_") as tmp:
        m = measure(args.build_dir or build(Path(tmp)), args.stop_time)
    print(json.dumps(m) if args.json else "\n".join(table(m)))


if __name__ == "__main__":
    main()
