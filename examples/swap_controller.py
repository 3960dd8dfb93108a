"""The paper's loop (sine_facac) with its controller swapped, by ``dmservo swap``, for the PI
controller of PiController.py (pythonfmu, beside this script); tracking compared with FACAC's.

    python examples/swap_controller.py     # after: pip install -e . && dmservo paper
"""
import argparse
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dmservo.build import ensure_built
from orchestrator import simulate

HERE = Path(__file__).resolve().parent
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--build-dir", type=Path, default=HERE.parent / "build", help="dmservo's build folder")
parser.add_argument("--out-dir", type=Path, default=HERE.parent / "results" / "examples")
args = parser.parse_args()
ssps = ensure_built(args.build_dir, print)
out = args.out_dir
out.mkdir(parents=True, exist_ok=True)

# 1. the PI controller as an FMU; in a shell: pythonfmu build -f examples/PiController.py -d OUT
subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(HERE / "PiController.py"), "-d", str(out)],
               check=True)
# 2. in a shell: dmservo swap sine_facac controller OUT/PiController.fmu -o OUT/sine_pi.ssp
subprocess.run([sys.executable, "-m", "dmservo.cli", "swap", "sine_facac", "controller", str(out / "PiController.fmu"),
                "-o", str(out / "sine_pi.ssp"), "--build-dir", str(args.build_dir)], check=True)

# 3. both loops; the error after the first second, as dmservo paper measures it
fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
for label, ssp in (("FACAC", ssps["sine_facac"]), ("PI", out / "sine_pi.ssp")):
    d = simulate(ssp).data
    e = d["plant.theta_m"] - d["scenario.theta_ref"]
    late = e[d["time"] > 1.0]
    print(f"{label}: tracking error after 1 s: RMS {np.sqrt(np.mean(late**2)):.4f} rad, max |e| "
          f"{np.abs(late).max():.4f} rad")
    top.plot(d["time"], d["plant.theta_m"], label=f"theta_m, {label}")
    bottom.plot(d["time"], e, label=label)
top.plot(d["time"], d["scenario.theta_ref"], "k--", lw=0.8, label="theta_ref")
top.set_ylabel("angle [rad]")
top.legend(fontsize=8)
bottom.set(xlabel="t [s]", ylabel="e = theta_m - theta_ref [rad]")
bottom.legend(fontsize=8)
fig.savefig(out / "swap_controller.png", dpi=120)
print(f"figure: {out / 'swap_controller.png'}")
