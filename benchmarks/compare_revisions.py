"""This working tree against a git revision (default HEAD): the same measurements, side by side.

The revision is exported (``git archive``) into a temporary folder, its FMUs and SSPs are built
with its own sources, and a small probe runs alternately on the revision and on the working tree,
each in a fresh process per round (``--rounds``, default 5; medians):

* ``sine_facac`` 10 s through ``simulate()`` (whole call, warm process: median of 3 in the probe):
  Gauss-Seidel at 1 ms and 10 ms, Jacobi at 1 ms;
* a one-step run (what a run costs apart from its steps: unpack, instantiate, initialize, free);
* per FMI call through ``FmuComponent``: get the plant's 10 outputs, set its 2 inputs, one
  scenario doStep (what the master pays per call, median of 20 000 calls).

Run:  python benchmarks/compare_revisions.py [--base HEAD] [--rounds 5]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import REPO, load_average, machine  # noqa: E402

#: import name -> folder, as in pyproject.toml's package-dir
PACKAGES = {"dmservo": "dmservo", "fmus.common": "fmus/common", "fmus.plant": "fmus/plant",
            "fmus.controller": "fmus/controller", "fmus.scenario": "fmus/scenario",
            "orchestrator": "orchestrator"}

PROBE = r'''
import json, statistics, sys, time
from orchestrator import FmuComponent, simulate
build = sys.argv[1]
ssp = f"{build}/ssp/sine_facac.ssp"
out = {}
simulate(ssp, stop_time=1.0)
def whole(**kw):
    ts = []
    for _ in range(3):
        t = time.perf_counter(); simulate(ssp, **kw); ts.append(time.perf_counter() - t)
    return statistics.median(ts)
out["gs_1ms"] = whole()
out["gs_10ms"] = whole(step_size=0.01)
out["jacobi_1ms"] = whole(algorithm="jacobi")
out["one_step"] = whole(stop_time=0.01, step_size=0.01)
def per_call(f, n=20000):
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(n): f()
        ts.append((time.perf_counter() - t) / n)
    return statistics.median(ts)
plant, scen = FmuComponent("plant", f"{build}/fmus/DualMotorPlant.fmu"), FmuComponent("scenario", f"{build}/fmus/ServoScenario.fmu")
for c in (plant, scen):
    c.instantiate(0.0, None); c.enter_initialization_mode(); c.exit_initialization_mode()
outs = [n for n, v in plant.variables.items() if v.causality == "output"]
get, set_ = plant.getter(outs), plant.setter(["u", "T_d"])
out["get_10"] = per_call(get)
out["set_2"] = per_call(lambda: set_([1.0, 0.0]))
k = [0]
def step():
    scen.do_step(k[0] * 1e-3, 1e-3); k[0] += 1
out["do_step_scenario"] = per_call(step)
print(json.dumps(out))
'''

ROWS = [("gs_1ms", "sine_facac 10 s, Gauss-Seidel, h = 1 ms (s)", 1.0),
        ("jacobi_1ms", "sine_facac 10 s, Jacobi, h = 1 ms (s)", 1.0),
        ("gs_10ms", "sine_facac 10 s, Gauss-Seidel, h = 10 ms (s)", 1.0),
        ("one_step", "one-step run: unpack, instantiate, initialize, free (ms)", 1e3),
        ("get_10", "FmuComponent: get the plant's 10 outputs (us)", 1e6),
        ("set_2", "FmuComponent: set the plant's 2 inputs (us)", 1e6),
        ("do_step_scenario", "FmuComponent: one doStep of the scenario (us)", 1e6)]


def export(revision: str, dest: Path) -> Path:
    """The revision's tree in ``dest/src`` and an import folder ``dest/pkgs`` pointing into it."""
    src, pkgs = dest / "src", dest / "pkgs"
    src.mkdir(parents=True)
    pkgs.mkdir()
    archive = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", revision], check=True,
                             capture_output=True).stdout
    tar = dest / "src.tar"
    tar.write_bytes(archive)
    with tarfile.open(tar) as t:
        t.extractall(src, filter="data")
    for name, folder in PACKAGES.items():
        os.symlink(src / folder, pkgs / name)
    return pkgs


def env_for(pkgs: Path | None) -> dict:
    env = dict(os.environ)
    if pkgs is not None:  # the exported revision's packages come first on the path
        env["PYTHONPATH"] = str(pkgs) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def build(pkgs: Path | None, out: Path) -> None:
    subprocess.run([sys.executable, "-m", "dmservo.cli", "build", "--out-dir", str(out)], check=True,
                   env=env_for(pkgs), stdout=subprocess.DEVNULL, cwd=out.parent)


def probe(pkgs: Path | None, build_dir: Path) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, str(build_dir)], check=True, capture_output=True, text=True,
                       env=env_for(pkgs), cwd=build_dir.parent)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD", help="git revision to compare with (default HEAD)")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="dmservo_compare_") as tmp:
        tmp = Path(tmp)
        pkgs = export(args.base, tmp / "base")
        build(pkgs, tmp / "base" / "build")
        (tmp / "new").mkdir()
        build(None, tmp / "new" / "build")
        runs = {"base": [], "new": []}
        for _ in range(args.rounds):
            runs["base"].append(probe(pkgs, tmp / "base" / "build"))
            runs["new"].append(probe(None, tmp / "new" / "build"))
    print(f"machine: {machine()}; load average {load_average()}")
    print(f"`python benchmarks/compare_revisions.py --base {args.base} --rounds {args.rounds}`: medians of "
          f"{args.rounds} rounds, each a fresh process per tree, alternating\n")
    print(f"| measurement | {args.base} | working tree | ratio |\n|---|---|---|---|")
    for key, label, scale in ROWS:
        base = statistics.median(r[key] for r in runs["base"]) * scale
        new = statistics.median(r[key] for r in runs["new"]) * scale
        print(f"| {label} | {base:.3g} | {new:.3g} | {base / new:.2f}x |")


if __name__ == "__main__":
    main()
