"""tau_c intervals under real sampling (issue 25, item 3): coverage of the true t63.

Per rig family (steptrials.FAMILIES), rate (200 / 500 Hz) and condition:
  locked-white   step on a sample, white noise (the case the old interval was built for);
  phase-white    step at a random sub-sample phase (fit.step.step_phase = unknown);
  phase-ar0.6    random phase and AR(1) position noise with phi = 0.6;
  locked-ar0.6   step on a sample, AR(1) phi = 0.6;
levels p_r0 = 0 / 2 / 3 bar at 5 bar supply (flat, knee, above), 0.2 mm rms, 1/6000. Prints
coverage with its Clopper-Pearson 95 % interval, the mean error and the median half-width.

    nice -n 10 .venv/bin/python bench/trials_tau_c.py [--trials 40] [--conditions locked-ar0.6]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.analysis import stepfit as sf  # noqa: E402
from pipeline.analysis import steptrials as st  # noqa: E402
from pipeline.params import load_params  # noqa: E402
from pipeline.stages.fit import fit_params  # noqa: E402

CONDITIONS = (("locked-white", False, 0.0, "on_sample"), ("phase-white", True, 0.0, "unknown"),
              ("phase-ar0.6", True, 0.6, "unknown"), ("locked-ar0.6", False, 0.6, "on_sample"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=40, help="trials per level and cell")
    ap.add_argument("--families", nargs="+", default=["emulated", "emulated-3ms-dv50-vr1.6",
                                                      "emulated-structural"])
    ap.add_argument("--rates", type=float, nargs="+", default=[200.0, 500.0])
    ap.add_argument("--levels", type=float, nargs="+", default=[0.0, 2.0, 3.0],
                    help="p_r0 levels, bar gauge (5 bar supply)")
    ap.add_argument("--conditions", nargs="+", default=[c[0] for c in CONDITIONS],
                    help="conditions to run (default all)")
    ap.add_argument("--old", action="store_true",
                    help="the old interval: step_phase on_sample for every condition")
    args = ap.parse_args()
    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    t0 = time.perf_counter()
    for name, pset, over in (f for f in st.FAMILIES if f[0] in args.families):
        for fs in args.rates:
            for cond, rand, phi, phase in (c for c in CONDITIONS if c[0] in args.conditions):
                hits = n = skipped = 0
                err, half = [], []
                for j, p_r0 in enumerate(lv * 1e5 for lv in args.levels):
                    truth = st.truth_run(pset, 5e5, p_r0, 3.0, over)
                    for seed in range(args.trials):
                        rng = np.random.default_rng([seed, j, int(fs), 3])
                        t, x, t_step = st.real_sampling_trial(truth, fs, rng, random_phase=rand,
                                                              ar_phi=phi)
                        f = sf.fit_step(t, x, t_step, fp.step, stroke_m=truth.stroke_m,
                                        rng=np.random.default_rng([seed, j, 5]),
                                        step_phase="on_sample" if args.old else phase)
                        if not np.isfinite(f.tau_c_s):
                            skipped += 1        # no tau_c (status in f.status): counted
                            continue
                        n += 1
                        hits += f.tau_c_lo_s <= truth.t63_s <= f.tau_c_hi_s
                        err.append(f.tau_c_s - truth.t63_s)
                        half.append(0.5 * (f.tau_c_hi_s - f.tau_c_lo_s))
                print(f"{name:24s} {fs:4.0f} Hz {cond:13s}: coverage {st.coverage_text(hits, n)}"
                      f", error mean {np.mean(err) * 1e3:+.3f} ms sd {np.std(err) * 1e3:.3f} ms, "
                      f"half-width median {np.median(half) * 1e3:.3f} ms, no tau_c {skipped}", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
