"""Localization before and after the wizards: the README's headline figure.

The scenario (resources/scenarios/default_field_errors.toml) is the default one's drone
over stations that stand as they do before stationing and rectification: heading off by
10 mrad, base tilted by 5 mrad, camera rolled by 1 degree, optical axis 5 mrad off in
azimuth and elevation. Three headless runs of the whole system on it, all over real
ZeroMQ links with one worker process per station, each with the same scripted operator
(slews O at the drone and drags a box round it; the back end hands it to the others):

1. before: the system believes the deployment file as it stands (the baseline);
2. the simulated technician runs the real rectification and stationing wizards on every
   station (`ols sim wizards`) and saves the corrected deployment file;
3. after: the system believes the corrected file; the world is the same.

Printed: the drone's track RMSE against the truth in each run over the epochs two or
more stations triangulated (and over all epochs, where a station that lost the drone
leaves bearing-only updates with a large reported error along the ray), the engine's
predicted 1-sigma for the geometry (Cramer-Rao from each station's bearing sigma as the
back end models it: pixel noise, PTU steps and the pointing sigma its stationing saved),
NEES, and the ratios after/predicted (goal <= 1.2) and before/after.

Run: python bench/field_errors.py [--duration 70] [--repeats 1] [--stations O,T1,T2]
(about 3 min per repeat on two cores; the runs are real time).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENARIO = ROOT / "resources" / "scenarios" / "default_field_errors.toml"
GOAL = 1.2  # after the wizards, RMSE <= GOAL x predicted


def _figures(report: dict, target: str) -> dict:
    nan = float("nan")
    t = report["targets"][target]
    if t.get("matched_track") is None:
        return {"rmse": nan, "pred": nan, "nees": nan, "epochs": 0, "share": 0.0, "rmse_all": nan, "nees_all": nan,
                "median": nan}

    def num(key: str) -> float:
        return nan if t.get(key) is None else float(t[key])
    return {"rmse": num("rmse_triangulated_m"), "pred": num("predicted_sigma_triangulated_median_m"),
            "nees": num("nees_mean_triangulated"), "share": t["triangulated_share"], "epochs": t["epochs"],
            "rmse_all": t["rmse_m"], "nees_all": t["nees_mean"], "median": num("median_error_triangulated_m")}


def main() -> int:
    from ols_app.commands.simrun import simulate
    from ols_app.commands.simwizards import run_technician
    from ols_app.sim.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # 20-90 s into the scenario the drone is 0.6-1.2 km from O, T1 and T2, within what their
    # 7 mm lenses can see; later it leaves T1's reach and two stations cannot tell a wrong lock
    ap.add_argument("--duration", type=float, default=70.0, help="seconds of each run (70)")
    ap.add_argument("--repeats", type=int, default=1, help="before/after pairs (1)")
    ap.add_argument("--stations", default="O,T1,T2",
                    help="stations in the runs (O,T1,T2: T3 is at the edge of the drone's loop)")
    ap.add_argument("--start", type=float, default=20.0, help="seconds into the scenario (20)")
    ap.add_argument("--fps", type=float, default=8.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None, help="keep the reports and the corrected file here")
    args = ap.parse_args()

    sc = load_scenario(SCENARIO)
    stations = [s.strip() for s in args.stations.split(",") if s.strip()]
    target = sc.targets[0]
    out = args.out or Path(tempfile.mkdtemp(prefix="ols_field_errors_"))
    out.mkdir(parents=True, exist_ok=True)
    corrected = out / "corrected.toml"
    t0 = time.monotonic()
    print(f"technician: rectification and stationing wizards on {', '.join(stations)} ...", flush=True)
    run_technician(SCENARIO, corrected, stations=stations, seed=0)  # prints its table
    print(f"  done in {time.monotonic() - t0:.0f} s; corrected deployment: {corrected}")

    runs: dict[str, list[dict]] = {"before": [], "after": []}
    for k in range(args.repeats):
        for name, config in (("before", None), ("after", corrected)):
            print(f"run {k + 1}/{args.repeats} {name} the wizards ({args.duration:g} s) ...", flush=True)
            rep = simulate(sc, args.duration, out / f"{name}_{k + 1}", scale=args.scale, fps=args.fps,
                           start=args.start, stations=stations, config=config, operator=("O", target), quiet=True)
            f = _figures(rep, target.id)
            runs[name].append(f)
            if not f["epochs"]:
                print("  no track of the drone")
                continue
            print(f"  triangulated epochs ({100 * f['share']:.0f} % of {f['epochs']}): RMSE {f['rmse']:.2f} m, median "
                  f"error {f['median']:.2f} m, predicted 1-sigma {f['pred']:.2f} m, NEES mean {f['nees']:.1f}; "
                  f"all epochs (bearing-only updates too): RMSE {f['rmse_all']:.2f} m, NEES mean {f['nees_all']:.1f}")

    def med(name: str, key: str) -> float:  # over the runs that had a track of the drone
        vals = [r[key] for r in runs[name] if r["epochs"]]
        return statistics.median(vals) if vals else float("nan")

    def tracked(name: str) -> str:
        return f"{sum(1 for r in runs[name] if r['epochs'])} of {len(runs[name])} runs had a track"

    before, after, pred = med("before", "rmse"), med("after", "rmse"), med("after", "pred")
    print()
    print(f"drone track RMSE over the epochs two or more stations triangulated, median of {args.repeats} run(s), "
          f"stations {', '.join(stations)}:")
    print(f"  before the wizards (baseline): {before:7.2f} m   NEES mean {med('before', 'nees'):.1f}; {tracked('before')}")
    print(f"  after the wizards:             {after:7.2f} m   NEES mean {med('after', 'nees'):.2f} (3 expected); "
          f"{tracked('after')}")
    print(f"  engine's predicted 1-sigma:    {pred:7.2f} m   (Cramer-Rao, each station's sigma as saved)")
    print(f"  all epochs, bearing-only updates too: before {med('before', 'rmse_all'):.2f} m, "
          f"after {med('after', 'rmse_all'):.2f} m")
    print(f"  after / predicted: {after / pred:.2f} (goal <= {GOAL});  before / after: {before / after:.0f}x")
    print(f"reports in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
