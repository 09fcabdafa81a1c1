"""Trials of the step and knee estimators against the simulator's truth (docs/fits.md tables).

Each level of the emulated step sweep is simulated once without noise at 10 kHz
(pipeline.analysis.steptrials); a trial decimates it and adds seeded rig noise (0.2 mm rms)
and 1/6000 quantization. Prints:
  1. coverage of the true t63 by the 95 % interval, median / max half-width, bias, per rate;
  2. the first-order model: worst misfit ratio (rms / noise) and worst |model tau_c / t63 - 1|
     over every level of the 4, 5 and 6 bar sweeps that reaches the end stop;
  3. C_re of the noise-free sweeps, and its moves when the top is cut to 3.5 bar, the step
     refined to 0.25 bar, and the flagged runs are left out (seeded noisy sweeps);
  4. coverage of the noise-free C_re by the knee interval over seeded noisy sweeps.

    .venv/bin/python bench/trials_fit.py [--step-trials 50] [--sweeps 100]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.analysis import knee as kn  # noqa: E402
from pipeline.analysis import stepfit as sf  # noqa: E402
from pipeline.analysis import steptrials as st  # noqa: E402
from pipeline.params import load_params  # noqa: E402
from pipeline.stages.fit import fit_params  # noqa: E402

COARSE = np.arange(9) * 0.5e5


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--step-trials", type=int, default=50, help="trials per level and rate")
    ap.add_argument("--sweeps", type=int, default=100)
    args = ap.parse_args()
    fp = fit_params(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    t_start = time.perf_counter()
    print("1. tau_c interval, emulated 5 bar sweep, levels 0 / 1 / 2 / 2.5 / 3 / 3.5 / 4 bar")
    levels = (0.0, 1e5, 2e5, 2.5e5, 3e5, 3.5e5, 4e5)
    for fs in (100.0, 1000.0):
        hits = n = 0
        half, err = [], []
        for j, p_r0 in enumerate(levels):
            truth = st.truth_run("emulated", 5e5, p_r0)
            for seed in range(args.step_trials):
                t, x = st.noisy_trial(truth, fs, np.random.default_rng([seed, j, int(fs), 1]))
                f = sf.fit_step(t, x, 0.0, fp.step, stroke_m=truth.stroke_m,
                                rng=np.random.default_rng([seed, j, 2]))
                assert f.tau_c_lo_s > 0
                hits += f.tau_c_lo_s <= truth.t63_s <= f.tau_c_hi_s
                half.append(0.5 * (f.tau_c_hi_s - f.tau_c_lo_s))
                err.append(f.tau_c_s - truth.t63_s)
                n += 1
        print(f"   {fs:6.0f} Hz: {n} trials, coverage {hits / n:.3f}, half-width median "
              f"{np.median(half) * 1e3:.3f} ms, max {np.max(half) * 1e3:.3f} ms; error mean "
              f"{np.mean(err) * 1e3:+.3f} ms, sd {np.std(err) * 1e3:.3f} ms")
    print("2. the first-order model on every level reaching the end stop (500 Hz, one seed)")
    worst_ratio, worst_rel, n_fit = 0.0, 0.0, 0
    for p_s in (4e5, 5e5, 6e5):
        steps = st.sweep_steps("emulated", p_s, COARSE, 500.0, fp.step, 3)
        ok = steps[steps["stop_source"] == "measured"]
        n_fit += len(ok)
        worst_ratio = max(worst_ratio, float(ok["model_misfit_ratio"].max()))
        worst_rel = max(worst_rel, float(ok["model_t63_rel_diff"].abs().max()))
    print(f"   {n_fit} runs: model rms / noise at most {worst_ratio:.2f}, |model tau_c / t63 - 1| "
          f"at most {worst_rel * 100:.3f} %")
    print("3. C_re (threshold knee) and its stability")
    for p_s in (4e5, 5e5, 6e5):
        def c(steps):
            r = kn.knee_table(steps, fp.knee, 1).iloc[0]
            return r["c_re"] if r["status"] == "ok" else float("nan")
        truth = c(st.sweep_steps("emulated", p_s, COARSE, 500.0, fp.step, None))
        moves = {"cut 3.5": [], "refine 0.25": [], "flags out": []}
        for seed in range(5):
            coarse = st.sweep_steps("emulated", p_s, COARSE, 500.0, fp.step, 100 + seed)
            fine = st.sweep_steps("emulated", p_s, np.arange(17) * 0.25e5, 500.0, fp.step,
                                  200 + seed)
            base = c(coarse)
            moves["cut 3.5"].append(abs(c(coarse[coarse["p_r0_gauge_pa"] <= 3.5e5]) - base))
            moves["refine 0.25"].append(abs(c(fine) - base))
            moves["flags out"].append(abs(c(coarse[coarse["status"] == "ok"]) - base))
        print(f"   {p_s / 1e5:g} bar: noise-free C_re {truth:.4f}; largest move over 5 seeds: "
              + ", ".join(f"{k} {max(v):.4f}" for k, v in moves.items()))
    print(f"4. knee interval coverage over {args.sweeps} seeded sweeps per supply (500 Hz)")
    for p_s in (4e5, 5e5, 6e5):
        truth = kn.knee_table(st.sweep_steps("emulated", p_s, COARSE, 500.0, fp.step, None),
                              fp.knee, 1).iloc[0]["c_re"]
        hits, width = 0, []
        for seed in range(args.sweeps):
            r = kn.knee_table(st.sweep_steps("emulated", p_s, COARSE, 500.0, fp.step,
                                             1000 + seed), fp.knee, 1).iloc[0]
            hits += r["status"] == "ok" and r["c_re_lo"] <= truth <= r["c_re_hi"]
            width.append(r["c_re_hi"] - r["c_re_lo"])
        print(f"   {p_s / 1e5:g} bar: coverage {hits / args.sweeps:.3f}, median width "
              f"{np.median(width):.4f}")
    print(f"({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
