"""A 20-run robustness study: ACAC and FACAC on 10 plants whose friction (F_c and F_s scaled by one
drawn factor, so that F_s >= F_c always holds) and load inertia J_m vary; tracking error plotted
against the friction factor.  The same from a shell:

    dmservo sweep --system sine_acac --system sine_facac --samples 10 --seed 1 \\
        --vary 'plant.F_c,plant.F_s=scale:uniform:0.5:3' --vary plant.J_m=normal:0.028:0.002

    python examples/sweep_friction.py      # after: pip install -e . && dmservo paper
"""
import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from dmservo.studies.sweep import run_study
from dmservo.studies.sweep.spec import build_spec

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--build-dir", type=Path, default=ROOT / "build", help="dmservo's build folder")
    parser.add_argument("--out-dir", type=Path, default=ROOT / "results" / "examples")
    parser.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    args = parser.parse_args()

    spec = build_spec(systems=["sine_acac", "sine_facac"], samples=10, seed=1,
                      vary=["plant.F_c,plant.F_s=scale:uniform:0.5:3", "plant.J_m=normal:0.028:0.002"])
    outcome = run_study(spec, args.out_dir / "sweep_friction.parquet", workers=args.workers, build_dir=args.build_dir,
                        progress=False)  # prints the summary; writes the table, its box plots and summary.json
    rows = outcome.table.to_pylist()  # or outcome.table.to_pandas()
    assert all(r["plant.F_s"] >= r["plant.F_c"] for r in rows)

    fig, ax = plt.subplots(figsize=(6, 4))
    for system in spec.systems:
        ok = [r for r in rows if r["system"] == system and r["status"] == "ok"]
        ax.plot([r["scale(plant.F_c,plant.F_s)"] for r in ok], [r["rms_error_before"] for r in ok], "o", label=system)
    ax.set(xlabel="friction factor (F_c, F_s x factor)", ylabel="RMS tracking error 1-5 s [rad]")
    ax.legend()
    fig.savefig(args.out_dir / "sweep_friction_scatter.png", dpi=120)
    print(f"figures: {outcome.plot_file}, {args.out_dir / 'sweep_friction_scatter.png'}")


if __name__ == "__main__":  # the Dask worker processes import this file too
    main()
