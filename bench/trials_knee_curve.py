"""Coverage of the fine-grid knee of the CURVE by the C_re interval (issue 25, item 2).

Per rig family (pipeline.analysis.steptrials.FAMILIES: two inside the emulator's family, two
outside: energy balance + cracking valves + single rod; valve delay 3 ms + dead volume 50 cm3 +
reservoir 1.6 L), supply and sweep design (0.5 and 0.25 bar between p_r0 = 0 and 0.8 P_s):
  truth = the threshold knee of the noise-free simulated curve on a 0.05-bar grid;
  trials = seeded noisy sweeps (500 Hz, 0.2 mm rms, 1/6000 quantization, 300 Pa on p_r);
prints the coverage of the truth by the curve knee's interval (knee.csv c_re_lo / c_re_hi)
and by the old design interval (linear interpolation, noise only), each with its
Clopper-Pearson 95 % interval, the median width and how often design advice was given.

    nice -n 10 .venv/bin/python bench/trials_knee_curve.py [--trials 40] [--supplies 4 5]
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.analysis import knee as kn  # noqa: E402
from pipeline.analysis import steptrials as st  # noqa: E402
from pipeline.params import load_params  # noqa: E402
from pipeline.stages.fit import fit_params  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=40, help="seeded sweeps per cell")
    ap.add_argument("--supplies", type=float, nargs="+", default=[4.0, 5.0], help="bar gauge")
    ap.add_argument("--families", nargs="+",
                    default=[f[0] for f in st.FAMILIES if "stickslip" not in f[0]])
    ap.add_argument("--designs", type=float, nargs="+", default=[0.5, 0.25], help="bar step")
    ap.add_argument("--fs", type=float, default=500.0)
    args = ap.parse_args()
    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    kp = replace(fp.knee, slowdowns=(fp.knee.rise_fraction,))   # the primary slowdown only
    t_start = time.perf_counter()
    tot = {"curve": [0, 0], "design": [0, 0]}
    for name, pset, over in (f for f in st.FAMILIES if f[0] in args.families):
        for ps_bar in args.supplies:
            ps = ps_bar * 1e5
            truth = st.fine_grid_truth(pset, ps, kp, fp.step, over)[kp.rise_fraction]
            for step_bar in args.designs:
                levels = np.arange(0.0, 0.8 * ps + 1.0, step_bar * 1e5)
                hit_c = hit_d = n = n_adv = 0
                width, err = [], []
                for seed in range(args.trials):
                    steps = st.sweep_steps(pset, ps, levels, args.fs, fp.step,
                                           5000 + seed, overrides=over)
                    k = kn.knee_table(steps, kp, seed).iloc[0]
                    n += 1
                    if k["status"] != "ok":
                        continue
                    hit_c += k["c_re_lo"] <= truth <= k["c_re_hi"]
                    # the old interval: the design knee's noise-only Monte Carlo, recomputed
                    tk = _design_interval(steps, kp, seed, ps)
                    hit_d += tk[0] <= truth <= tk[1]
                    width.append(k["c_re_hi"] - k["c_re_lo"])
                    err.append(k["c_re"] - truth)
                    n_adv += bool(str(k["design_advice"] or "").strip() and
                                  str(k["design_advice"]) != "nan")
                for key, h in (("curve", hit_c), ("design", hit_d)):
                    tot[key][0] += h
                    tot[key][1] += n
                print(f"{name:24s} {ps_bar:g} bar, {step_bar:g}-bar design: truth C_re "
                      f"{truth:.4f}; curve interval covers {st.coverage_text(hit_c, n)}, "
                      f"median width {np.median(width):.4f}, error mean {np.mean(err):+.4f} "
                      f"sd {np.std(err):.4f}; design interval {st.coverage_text(hit_d, n)}; "
                      f"advice in {n_adv}/{n}", flush=True)
    print(f"all cells: curve {st.coverage_text(*tot['curve'])}; design "
          f"{st.coverage_text(*tot['design'])} ({time.perf_counter() - t_start:.0f} s)")
    return 0


def _design_interval(steps, kp, seed, ps) -> tuple[float, float]:
    """(lo, hi) in C_re of the threshold (design) knee's noise-only interval."""
    p = steps["p_r0_gauge_pa"].to_numpy(float)
    cen = (steps["knee_role"] == "censored").to_numpy()
    tau = np.where(cen, steps["tau_c_lower_bound_s"].to_numpy(float),
                   steps["tau_c_s"].to_numpy(float))
    use = steps["knee_role"].isin(["measured", "censored"]).to_numpy()
    lv = kn.levels_of(p[use], tau[use], steps["se_tau_c_s"].to_numpy(float)[use], cen[use])
    tk = kn.threshold_knee(lv, ps, kp, np.random.default_rng([seed, int(ps)]))
    return tk.knee_lo_pa / ps, tk.knee_hi_pa / ps


if __name__ == "__main__":
    raise SystemExit(main())
