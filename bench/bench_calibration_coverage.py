"""Coverage of the calibration's intervals (issue 15, part 3): over seeded emulations, how
often each identifiable parameter's 95 % interval holds the truth (target >= 90 %).

    nice -n 19 .venv/bin/python bench/bench_calibration_coverage.py [--trials 40]
        [--first-seed 0] [--method auto|sandwich|block_bootstrap|covariance] [--t-end 12]

Each trial: the paper-figures model with known knobs (TRUTH), a 12 s cyclic capture run at
200 Hz, measured with the rig's sensor noise (seed = first-seed + trial), calibrated from
paper-figures with the knobs' bounds as in tests/test_calibrate.py (x and p_r channels, 50 Hz
grid) and the interval settings of params.yaml validate.calibration (method: --method, default
the shipped one). Prints per trial the estimates and whether each interval covers, then per
knob the coverage among the trials where it was reported identifiable and the standardized
error (estimate - truth) / (half-width / 1.96) as mean and sd (right intervals: ~0 and ~1), and
exits 1 if any knob is below --target. 1-3 s per trial at load 2-5; tests/test_calibrate.py
checks the mechanism.

Measured (session 5, load 2-5; every knob identifiable in every trial), coverage per knob
Cf / hose_volume_r_m3 / dead_volume_m3 / coulomb_extend_n / B_kg_s:
- auto (shipped; 2 strokes per direction -> sandwich), seeds 0-39: 98 / 92 / 90 / 98 / 95 %
  (exit 0); seeds 40-79 (--first-seed 40): 92 / 92 / 92 / 100 / 98 % (exit 0); seeds 80-119:
  95 / 98 / 95 / 92 / 100 % (exit 0); all 120: 95.0 / 94.2 / 92.5 / 96.7 / 97.5 %;
- --method covariance, seeds 0-39: 95 / 82 / 82 / 78 / 88 % (exit 1);
- --method block_bootstrap, seeds 0-39: 88 / 82 / 80 / 92 / 80 % (exit 1).
40 trials at least: with 20, an exact 95 % interval is below 18/20 for one of five knobs with
probability 0.32. Diagnosis and table: docs/validation.md, Calibration.
`--linear-analog` (about 1 min): the evidence for auto's threshold (bootstrap_min_blocks = 10),
on a linear model, 200 repetitions: block bootstrap coverage 82-84 % at 2 strokes per direction,
92-94 % at 10 with white noise; with an offset shared by each stroke 65-74 % at 2, 86-88 % at
10, 92-94 % at 20, where the sandwich stays at 55-72 %.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.analysis.calibrate import (INTERVAL_METHODS, CalibrationParams,  # noqa: E402
                                         apply_knobs, calibrate, calibration_run)
from pipeline.analysis.validate import spec_for_run  # noqa: E402
from pipeline.model.emulate import SensorParams, measure  # noqa: E402
from pipeline.model.params import model_params  # noqa: E402
from pipeline.model.scenarios import scenario_specs  # noqa: E402
from pipeline.model.simulate import simulate  # noqa: E402
from pipeline.params import build, load_params  # noqa: E402

TRUTH = {"Cf": 0.55, "hose_volume_r_m3": 4.0e-4, "dead_volume_m3": 2.0e-5,
         "coulomb_extend_n": 15.0, "B_kg_s": 20.0}
BOUNDS = {"Cf": {"min": 0.3, "max": 1.0, "initial": 0.65},
          "hose_volume_r_m3": {"min": 0.0, "max": 2.0e-3, "initial": 2.0e-4},
          "dead_volume_m3": {"min": 2.0e-6, "max": 1.0e-4, "initial": 3.0e-5},
          "coulomb_extend_n": {"min": 0.0, "max": 100.0, "initial": 5.0},
          "B_kg_s": {"min": 0.0, "max": 200.0, "initial": 50.0}}


def linear_analog(reps: int = 200, seed: int = 0) -> int:
    """The interval rule's evidence (`--linear-analog`): a linear model (3 parameters, blocks
    of 40 points, two strata = directions) with white noise, or with an offset shared by each
    block (sd 0.5 against noise 1: model error correlated within a stroke); coverage of the
    95 % block bootstrap (400 replicates) and HC0 sandwich intervals by strokes per direction."""
    from pipeline.analysis.calibrate import block_bootstrap, sandwich_covariance
    rng = np.random.default_rng(seed)
    per, k = 40, 3
    for nps in (2, 3, 5, 10, 20):
        for offset_sd in (0.0, 0.5):
            hits_b, hits_s = np.zeros(k), np.zeros(k)
            for _ in range(reps):
                nb = 2 * nps
                ids = np.repeat(np.arange(1, nb + 1), per)
                jac = rng.normal(size=(ids.size, k)) + np.repeat(rng.normal(size=(nb, k)), per, axis=0)
                e = offset_sd * np.repeat(rng.normal(size=nb), per) + rng.normal(size=ids.size)
                beta = np.linalg.lstsq(jac, e, rcond=None)[0]
                r = e - jac @ beta
                d = block_bootstrap(jac, r, ids, np.ones(k), 400, rng)
                lo, hi = np.quantile(beta + d, [0.025, 0.975], axis=0)
                hits_b += (lo <= 0) & (0 <= hi)
                se = np.sqrt(np.diag(sandwich_covariance(jac, r, np.ones(k))[0]))
                hits_s += np.abs(beta) <= 1.96 * se
            print(f"strokes per direction {nps:2d}, block offset sd {offset_sd}: block bootstrap "
                  f"{np.round(hits_b / reps, 2)}, sandwich {np.round(hits_s / reps, 2)}", flush=True)
    return 0


def cp_quantile(cp: CalibrationParams) -> float:
    """The normal quantile of the interval's confidence (a half-width / this = a standard error)."""
    from scipy import stats
    return float(stats.norm.ppf(0.5 + cp.confidence / 2))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--method", default=None, choices=("auto",) + INTERVAL_METHODS,
                    help="interval method (default: validate.calibration.interval_method)")
    ap.add_argument("--first-seed", type=int, default=0, help="trial i uses seed first-seed + i")
    ap.add_argument("--target", type=float, default=0.90)
    ap.add_argument("--t-end", type=float, default=12.0)
    ap.add_argument("--linear-analog", action="store_true",
                    help="only the linear-model check of the interval rule (seconds)")
    args = ap.parse_args()
    if args.linear_analog:
        return linear_analog()
    params = load_params(ROOT / "params.yaml")
    start = model_params(params, "paper-figures")
    truth = apply_knobs(start, TRUTH)
    spec = dataclasses.replace(scenario_specs(params, "cyclic-reservoir")[0], t_end_s=args.t_end,
                               sample_rate_hz=200.0)
    sim = simulate(truth, spec)
    # the pipeline's interval settings (validate.calibration); knobs, channels and no static
    # friction coupling as the truth was made (the truth inside the model family)
    vc = params["validate"]["calibration"]
    interval_keys = ("interval_method", "bootstrap_min_blocks", "bootstrap_draws",
                     "bootstrap_seed", "confidence", "identifiable_rel_halfwidth", "ar1_inflation",
                     "phi_max", "max_nfev", "tolerance", "diff_step", "jacobian_rel_step",
                     "x_scale_m", "p_scale_pa")
    cp = build(CalibrationParams, {**{k: vc[k] for k in interval_keys}, "parameters": BOUNDS,
                                   "channels": ["x_m", "p_r_pa"],
                                   "interval_method": args.method or vc["interval_method"]},
               "bench.calibration")
    hits: dict[str, list[bool]] = {k: [] for k in TRUTH}
    zs: dict[str, list[float]] = {k: [] for k in TRUTH}
    used: dict[str, int] = {}
    t0 = time.perf_counter()
    for trial in range(args.first_seed, args.first_seed + args.trials):
        samples = pd.DataFrame({"t_s": sim.t_s, **measure(sim, SensorParams(),
                                                          np.random.default_rng(trial))})
        meta = {**sim.meta, "source": "emulated", "run_id": f"trial{trial}"}
        run = calibration_run(meta, samples, spec_for_run(meta, samples), 50.0)
        res = calibrate(start, [run], cp)
        used[res.interval_method] = used.get(res.interval_method, 0) + 1
        line = []
        for e in res.estimates:
            cover = e["lo"] <= TRUTH[e["name"]] <= e["hi"]
            if e["identifiable"]:
                hits[e["name"]].append(cover)
                # standardized error: mean ~0 (no bias), sd ~1 (interval as wide as the spread)
                zs[e["name"]].append((e["value"] - TRUTH[e["name"]]) / (0.5 * (e["hi"] - e["lo"]))
                                     * cp_quantile(cp))
            line.append(f"{e['name']} {e['value']:.4g} [{e['lo']:.4g}, {e['hi']:.4g}]"
                        f"{'' if e['identifiable'] else ' (not identifiable)'}"
                        f"{' covers' if cover else ' MISSES'}")
        print(f"trial {trial:2d} ({res.nfev} evaluations, {res.seconds:.1f} s): " + "; ".join(line),
              flush=True)
    print(f"\n{args.trials} trials, interval_method {cp.interval_method} (used: "
          f"{', '.join(f'{k} {v}' for k, v in used.items())}), {time.perf_counter() - t0:.0f} s")
    ok = True
    for name, h in hits.items():
        cov = float(np.mean(h)) if h else float("nan")
        ok &= bool(h) and cov >= args.target
        z = np.array(zs[name])
        print(f"  {name:18s} identifiable in {len(h):2d}/{args.trials}, coverage "
              f"{cov:.0%} (target {args.target:.0%}); (estimate - truth) / (half-width / "
              f"{cp_quantile(cp):.2f}): mean {z.mean():+.2f}, sd {z.std(ddof=1):.2f}"
              if len(z) > 1 else f"  {name:18s} identifiable in {len(h):2d}/{args.trials}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
