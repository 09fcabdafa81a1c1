"""Validation: simulation against experiment and against the paper. Pure.

    from pipeline.analysis.validate import ValidateParams, validation_report
    validation, metrics, plots = validation_report(runs, vp=..., kin=..., fit=..., start=...,
                                                   table1=..., table1_specs=..., reference=...)

Every function here takes run metadata (dicts of strings, pipeline/schema.py), sample tables
(t_s, x_m, p_a_pa, p_b_pa, p_r_pa, p_s_pa, valve; absolute Pa) and frozen parameter objects,
and returns data; none opens a file or reads params.yaml. Definitions: docs/validation.md.

The package, by job:
- params.py: params.yaml `validate:` (tolerances, calibration, what-if, decision);
- matching.py: scenario keys, pairing experiment runs with simulated runs, on-demand specs;
- traces.py: alignment at the command edges and trace deviations;
- scalars.py: cyclic-run scalars (the speed-fall loop), scalar / tau_c / knee comparisons;
- pairs.py: the per-run work of one model variant (memo, mapper);
- paper.py: the paper table, driven by its spec table;
- decision.py: where to stop capturing, stored exergy, what-if C_re (calibrated model);
- insample.py: calibration per rig, in-sample marks, leave-one-supply-out;
- report.py: orchestration, metrics.json and the plot tables.

Sources: experiment runs are source "rig" or "emulated" (SYNTHETIC: the simulator with friction
and sensor noise, never a measurement; every row computed from one carries synthetic=True);
simulated runs are source "sim" (pipeline/schema.py).
"""
from pipeline.analysis.validate.common import Run, clean, finite, records, verdict_counts
from pipeline.analysis.validate.matching import (command_edges, longest, match_runs,
                                                 model_for_run, same_scenario, scenario_key,
                                                 scenario_label, sim_run, spec_for_run)
from pipeline.analysis.validate.pairs import OnDemand, compare_variant, knees, pair_work, steps_table
from pipeline.analysis.validate.paper import PAPER_SPECS, paper_summary, paper_table
from pipeline.analysis.validate.params import (TOLERANCE_KEYS, Tolerance,
                                               ValidateParams)
from pipeline.analysis.validate.report import validation_report
from pipeline.analysis.validate.scalars import (compare_knees, compare_scalars, compare_steps,
                                                cyclic_extras, first_slow_stroke, run_scalars,
                                                speed_fall)
from pipeline.analysis.validate.traces import (align_at_edges, compare_traces, deviation,
                                               trace_comparison)
from pipeline.analysis.validate.decision import (DecisionParams, Variant, c_re_from_draws,
                                                 c_re_sweep, capture_stop_run, linearize,
                                                 closed_exergy_j, stop_pressure, whatif_table)
from pipeline.schema import EXPERIMENT_SOURCES, SIM_SOURCE, SYNTHETIC_SOURCES, is_synthetic

__all__ = [n for n in dir() if not n.startswith("_")]
