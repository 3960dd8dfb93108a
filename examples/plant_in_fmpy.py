"""The plant FMU alone in fmpy: a 10 V step of the command at 0.1 s, the load angle and the gear
contact torques plotted.

    python examples/plant_in_fmpy.py       # after: pip install -e . && dmservo paper
"""
import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # a file, with or without a display
import matplotlib.pyplot as plt
import numpy as np
from fmpy import read_model_description, simulate_fmu

from dmservo.build import ensure_built

ROOT = Path(__file__).resolve().parents[1]
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--build-dir", type=Path, default=ROOT / "build", help="dmservo's build folder")
parser.add_argument("--out-dir", type=Path, default=ROOT / "results" / "examples")
args = parser.parse_args()
ensure_built(args.build_dir, print)  # builds the FMUs only if dmservo paper has not
fmu = args.build_dir / "fmus" / "DualMotorPlant.fmu"

# every parameter with its start value and unit (dmservo params FMU prints the same with descriptions)
for v in read_model_description(fmu).modelVariables:
    if v.causality == "parameter" and v.name in ("J_m", "F_c", "F_s", "alpha", "w"):
        print(f"{v.name} = {v.start} {v.unit or ''}  ({v.description})")

# the inputs over time: u steps from 0 to 10 V at 0.1 s, no load torque
signals = np.array([(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.1, 10.0, 0.0), (1.0, 10.0, 0.0)],
                   dtype=[("time", float), ("u", float), ("T_d", float)])
# any parameter by name: here a load 25 % heavier than Table 1's
result = simulate_fmu(fmu, stop_time=1.0, output_interval=1e-3, input=signals, start_values={"J_m": 0.035},
                      output=["theta_m", "omega_m", "tau_1", "tau_2"])
print(f"theta_m(1 s) = {result['theta_m'][-1]:.4f} rad, omega_m(1 s) = {result['omega_m'][-1]:.3f} rad/s")

fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
top.plot(result["time"], result["theta_m"])
top.set_ylabel("theta_m [rad]")
bottom.plot(result["time"], result["tau_1"], label="tau_1")
bottom.plot(result["time"], result["tau_2"], label="tau_2")
bottom.set(xlabel="t [s]", ylabel="contact torque [N.m]")
bottom.legend()
args.out_dir.mkdir(parents=True, exist_ok=True)
fig.savefig(args.out_dir / "plant_in_fmpy.png", dpi=120)
print(f"figure: {args.out_dir / 'plant_in_fmpy.png'}")
