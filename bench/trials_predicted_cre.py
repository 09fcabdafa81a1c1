"""Coverage of the predicted C_re's interval (issue 15, part 3): over seeded emulations whose
truth lies inside the calibrated model family, how often C_re predicted from the calibration
(with its interval from the calibration's parameter draws) holds the truth's C_re.

    nice -n 10 .venv/bin/python bench/trials_predicted_cre.py [--trials 20] [--target 0.9]
        [--family in|out] [--out-parts valve friction dead supply] [--valve-delay-ms 3]
        [--first-seed 0]

Each trial (seed = trial number):
- truth: the start model (validate.model_set, paper-figures) with the calibration's knobs
  (validate.calibration.parameters) set to CENTER x (1 + SPREAD u), u uniform in [-1, 1] per
  knob, static friction = static_over_coulomb x Coulomb, as the calibration assumes: a model
  inside the calibrated family with known knob values;
- data: the two runs the pipeline calibrates on (cyclic to atmosphere and cyclic capture, 5 bar,
  their first validate.calibration.max_duration_s at 200 Hz), measured with the rig's sensor
  noise (pipeline.model.emulate.measure, seeded);
- calibration as the pipeline does it (insample.calibration_task + calibrate, every setting of
  params.yaml `validate.calibration`; --max-nfev lowers the evaluation bound if asked);
- prediction as the decision does it: C_re at 5 bar of model_for_run(calibrated model, run) with
  its interval from validate.decision.c_re_draws (200) of the calibration's draws
  (validate.decision.c_re_from_draws);
- truth's C_re: the same knee estimator on the truth model's noise-free sweep (c_re_sweep).
--family out (issue 25): the truth is moved outside the calibrated family by out_of_family(), what
the calibration's knobs cannot express: a 3 ms valve delay, breakaway friction 2.5 x Coulomb
(the calibration ties it to static_over_coulomb x Coulomb) with a slower Stribeck decay, and
chamber B's dead volume twice chamber A's (the calibration has one dead volume for both).
The report withholds a prediction whose calibration misfits beyond its noise
(decision.prediction_withheld_reason; calibrate.misfit_over_noise per run channel above
validate.decision.predict_max_misfit_over_noise) or whose residuals ask for a change no knob
expresses (the score test of calibrate.OMITTED_DIRECTIONS, validate.decision.
predict_omitted_alpha): printed per trial (each direction's z and estimate), with the coverage
among the published predictions, the withheld share and which test withheld. Trial i uses
seed first_seed + i; seeds 0-19 were seen while the tests were developed (session 8: the misfit
threshold; session 9: the score test), so final numbers use --first-seed 100. --dump DIR pickles each trial's calibration
task, result and prediction (for studying a detector without recalibrating).
Prints each trial and the coverage; exit 1 when the coverage is below --target. Not a test
(tests/test_decision_intervals.py checks the mechanism).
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

from pipeline.analysis.calibrate import apply_knobs, calibrate  # noqa: E402
from pipeline.analysis.validate import Run, ValidateParams, model_for_run  # noqa: E402
from pipeline.analysis.validate.decision import (c_re_from_draws, c_re_sweep,  # noqa: E402
                                                 prediction_withheld_reason)
from pipeline.analysis.steptrials import clopper_pearson, coverage_text  # noqa: E402
from pipeline.analysis.validate.insample import calibration_task  # noqa: E402
from pipeline.model.emulate import SensorParams, measure  # noqa: E402
from pipeline.model.params import model_params  # noqa: E402
from pipeline.model.scenarios import scenario_specs  # noqa: E402
from pipeline.model.simulate import simulate  # noqa: E402
from pipeline.params import build, load_params  # noqa: E402
from pipeline.analysis.fitparams import FitParams  # noqa: E402

# the truth's knobs: about the emulated rig's values (params.yaml model.sets.emulated), each
# varied by +-SPREAD per trial
CENTER = {"Cf": 0.6, "exhaust_asymmetry": 0.88, "hose_volume_r_m3": 3.0e-4,
          "dead_volume_m3": 2.5e-5, "coulomb_extend_n": 12.0, "coulomb_retract_n": 22.0,
          "B_kg_s": 20.0}
SPREAD = 0.15
SUPPLY_PA = 5e5
# a mildly different rig (--family out): valve delay, friction law, dead volumes
OUT_VALVE_DELAY_S = 0.003
OUT_STATIC_OVER_COULOMB = 2.5
OUT_STRIBECK_M_S = 0.02
OUT_DEAD_B_OVER_A = 2.0
OUT_SUPPLY_FACTOR = 1.2        # the supply path 1.2 x against the exhaust paths (Cf ties them)


OUT_PARTS = ("valve", "friction", "dead")
OUT_CHOICES = OUT_PARTS + ("supply",)    # "supply": only when asked for (not in the default)


def out_of_family(truth, parts=OUT_PARTS, valve_delay_s=OUT_VALVE_DELAY_S):
    """The truth model moved outside the calibrated family (see the module text); parts: which
    of the changes (valve delay, friction law, dead volumes; "supply": the supply path
    OUT_SUPPLY_FACTOR x against the exhaust paths) to make."""
    change = {}
    if "valve" in parts:
        change.update(valve_delay_s=valve_delay_s)
    if "friction" in parts:
        change.update(stribeck_velocity_m_s=OUT_STRIBECK_M_S,
                      static_extend_n=OUT_STATIC_OVER_COULOMB * truth.coulomb_extend_n,
                      static_retract_n=OUT_STATIC_OVER_COULOMB * truth.coulomb_retract_n)
    if "dead" in parts:
        change.update(dead_volume_b_m3=OUT_DEAD_B_OVER_A * truth.dead_volume_a_m3)
    if "supply" in parts:
        supply = truth.supply_Av_m2 if truth.supply_Av_m2 > 0 else truth.Av_m2
        change.update(supply_Av_m2=OUT_SUPPLY_FACTOR * supply)
    return dataclasses.replace(truth, **change)


def truth_model(start, knobs: list[str], rng: np.random.Generator, soc: float):
    values = {k: CENTER[k] * (1 + SPREAD * rng.uniform(-1, 1)) for k in knobs}
    return apply_knobs(start, values, soc, base=start), values


def emulated_run(truth, params: dict, exhaust: str, t_end_s: float, rng) -> Run:
    spec = dataclasses.replace(scenario_specs(params, f"cyclic-{exhaust}")[0], t_end_s=t_end_s,
                               sample_rate_hz=200.0, supply_gauge_pa=SUPPLY_PA)
    sim = simulate(truth, spec)
    meta = dict(sim.meta, source="emulated", rig_id="trial",
                run_id=f"trial_cyclic_{exhaust}")
    meta.pop("model_parameter_set", None)
    return Run(meta, pd.DataFrame({"t_s": sim.t_s, **measure(sim, SensorParams(), rng)}))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--target", type=float, default=0.90)
    ap.add_argument("--family", choices=("in", "out"), default="in",
                    help="truth inside the calibrated family, or outside it (out_of_family)")
    ap.add_argument("--out-parts", nargs="+", choices=OUT_CHOICES, default=list(OUT_PARTS),
                    help="with --family out: which changes to make (default all three)")
    ap.add_argument("--max-nfev", type=int, default=0,
                    help="lower validate.calibration.max_nfev to this (0: as params.yaml)")
    ap.add_argument("--valve-delay-ms", type=float, default=OUT_VALVE_DELAY_S * 1e3,
                    help="with --out-parts valve: the truth's valve delay (default 3 ms)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seed of the first trial (trial i uses seed first_seed + i); seeds "
                         "0-19 were seen while developing the withholding tests")
    ap.add_argument("--dump", type=Path, default=None,
                    help="pickle each trial's calibration task, result and prediction here")
    args = ap.parse_args()
    params = load_params(ROOT / "params.yaml")
    vp = build(ValidateParams, params["validate"], "validate")
    fit = build(FitParams, params["fit"], "fit")
    cp, dp = vp.calibration, vp.decision
    if args.max_nfev:
        cp = dataclasses.replace(cp, max_nfev=args.max_nfev)
    start = model_params(params, vp.model_set)
    knobs = list(cp.parameters)
    t_end = cp.max_duration_s or 18.0
    print(f"{args.trials} trials ({args.family} of the family"
          + (f": {'+'.join(args.out_parts)} of valve delay {args.valve_delay_ms:g} ms, static {OUT_STATIC_OVER_COULOMB:g}"
             f" x Coulomb, Stribeck {OUT_STRIBECK_M_S:g} m/s, dead volume B {OUT_DEAD_B_OVER_A:g}"
             f" x A, supply path {OUT_SUPPLY_FACTOR:g} x" if args.family == "out" else "") + f"): truth = {vp.model_set} with {', '.join(knobs)} at "
          f"CENTER x (1 +- {SPREAD:g}); cyclic atmosphere + capture runs, {t_end:g} s at 200 Hz, "
          f"5 bar; calibration: params.yaml (max_nfev {cp.max_nfev}, {cp.interval_method}, "
          f"{cp.bootstrap_draws} draws); C_re from {dp.c_re_draws} draws, whatif "
          f"linearization step {dp.c_re_rel_step:g}", flush=True)
    hits, widths, errors, withheld, whys = [], [], [], [], []
    t0 = time.perf_counter()
    for trial in range(args.first_seed, args.first_seed + args.trials):
        rng = np.random.default_rng(trial)
        truth, values = truth_model(start, knobs, rng, cp.static_over_coulomb)
        if args.family == "out":
            truth = out_of_family(truth, args.out_parts, args.valve_delay_ms * 1e-3)
        runs = [emulated_run(truth, params, ex, t_end, rng) for ex in ("atmosphere", "reservoir")]
        task = calibration_task(start, runs, cp)
        cal = calibrate(*task)
        model = model_for_run(cal.model, runs[1].meta)
        pred = c_re_from_draws(cal, SUPPLY_PA, dp, fit, n_draws=dp.c_re_draws,
                               rel_step=dp.c_re_rel_step,
                               static_over_coulomb=cp.static_over_coulomb, model=model,
                               tag=f"trial{trial}")
        true_c = c_re_sweep(truth, SUPPLY_PA, dp, fit, f"truth{trial}")["c_re"]
        cover = bool(pred["c_re_lo"] <= true_c <= pred["c_re_hi"])
        hits.append(cover)
        widths.append(pred["c_re_hi"] - pred["c_re_lo"])
        errors.append(pred["c_re"] - true_c)
        par = [f"{e['name']}" for e in cal.estimates
               if not (e["lo"] <= values[e["name"]] <= e["hi"])]
        ident = sum(e["identifiable"] for e in cal.estimates)
        why = prediction_withheld_reason(cal, dp)      # as the report decides
        withheld.append(bool(why))
        whys.append(why)
        if args.dump:
            import pickle
            args.dump.mkdir(parents=True, exist_ok=True)
            (args.dump / f"{args.family}{trial:02d}.pkl").write_bytes(pickle.dumps(
                dict(task=task, cal=cal, pred=pred, true_c=true_c, values=values)))
        print(f"trial {trial:2d}: truth C_re {true_c:.6f}, predicted {pred['c_re']:.6f} "
              f"[{pred['c_re_lo']:.6f}, {pred['c_re_hi']:.6f}] ({pred['draws']} draws, "
              f"{pred['draws_failed']} failed) {'covers' if cover else 'MISSES'}; error "
              f"{pred['c_re'] - true_c:+.2e}; calibration {cal.nfev} evaluations "
              f"{cal.seconds:.1f} s, success {cal.success}, {ident}/{len(knobs)} identifiable, "
              f"parameter intervals missing the truth: {', '.join(par) or 'none'}; misfit over "
              f"noise {cal.worst_misfit[1]:.2f} ({cal.worst_misfit[0]}); omitted-direction z "
              + ", ".join(f"{k} {t.get('z', float('nan')):+.1f} ({t.get('theta', float('nan')):+.2g})"
                          for k, t in cal.omitted.items()) + "; "
              f"{'WITHHELD: ' + why if why else 'published'}", flush=True)
    cov = float(np.mean(hits))
    print(f"\ncoverage of the predicted C_re's 95 % interval: {coverage_text(sum(hits), len(hits))}"
          f" (target {args.target:.0%}); median width {np.median(widths):.2e}, median "
          f"|error| {np.median(np.abs(errors)):.2e}; "
          f"{time.perf_counter() - t0:.0f} s")
    pub = [h for h, w in zip(hits, withheld) if not w]
    by = {"misfit test": sum("sample-to-sample noise" in w for w in whys),
          "omitted-direction test": sum("score test" in w for w in whys)}
    print("withheld by " + ", ".join(f"{k}: {v}" for k, v in by.items()) + " (a trial may "
          "count in both)")
    print(f"withheld by the report's rule (decision.prediction_withheld_reason): "
          f"{sum(withheld)}/{len(withheld)}; coverage of the published ones: "
          f"{sum(pub)}/{len(pub)}" + (f" [{clopper_pearson(sum(pub), len(pub))[0]:.3f}, "
                                       f"{clopper_pearson(sum(pub), len(pub))[1]:.3f}]"
                                       if pub else ""))
    return 0 if cov >= args.target else 1


if __name__ == "__main__":
    sys.exit(main())
