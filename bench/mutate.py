"""Mutation run: does each core module's test set catch a wrong line?

    .venv/bin/python bench/mutate.py [--module NAME ...] [--max-per-module N] [--seed S]
                                     [--timeout SECONDS] [--jobs 2] [--list] [--only PATH:LINE]

For every module in MODULES it enumerates the mutants one AST walk finds (comparison operators
flipped or loosened, arithmetic operators swapped, numeric constants moved, `and`/`or`
swapped, `not` dropped, a `return` of a value replaced by `return None`, a boolean constant
negated), draws at most --max-per-module of them (seeded, so two runs draw the same), and for
each one runs that module's tests (TESTS) in a scratch copy of the tree with the mutant in
place. A mutant is *killed* when the tests fail or time out, *survives* when they pass. It
prints, per module and in all, the kill rate with a Clopper-Pearson 95 % interval and lists
the survivors (file:line, what changed), so a reader can judge each one (an equivalent
mutant cannot be killed by any test).

The real tree is never touched: the copy lives under a temporary directory and each mutant is
written there and restored. Each module's tests are first run on the unmutated copy: if
they fail there (or a test file is missing), nothing is counted and the exit status is 2.
Exit status 1 when the kill rate of any module is below --target (0.90 by default), 0
otherwise. Each module draws its mutants from its own generator (seed and path), so a module
run alone draws what it draws in a run of all. This is a bench script, not a test: a full run takes tens of
minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import ast
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from pipeline.analysis.steptrials import clopper_pearson  # noqa: E402  (the one home)


ROOT = Path(__file__).resolve().parent.parent

# module (relative path) -> the tests that are meant to hold it
_KS = "tests/test_kill_survivors.py::"
MODULES: dict[str, list[str]] = {
    "pipeline/ingest/checks.py": ["tests/test_kill_seed4.py", "tests/test_kill_checks.py"],
    "pipeline/formats/plc_csv.py": ["tests/test_kill_seed3.py", "tests/test_kill_plc_csv.py",
                                    _KS + "test_plc_csv_kpa_columns_become_absolute_pascal",
                                    _KS + "test_plc_csv_the_same_run_in_bar_mpa_and_pa_reads_alike",
                                    "tests/test_formats_csv.py"],
    "pipeline/formats/mcap_read.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_formats_mcap.py", "tests/test_kill_mcap.py",
                                      # integration tests that read MCAP files (session 10): the official
                                      # writer, fuzzed files, profiled topics, rig-block batches
                                      "tests/test_fuzz_mcap.py", "tests/test_profiles_mcap.py",
                                      "tests/test_rigblock_batch.py"],
    "pipeline/formats/rigblock.py": ["tests/test_formats_mcap.py"],
    "pipeline/formats/atomic.py": [_KS + "test_atomic_open_leaves_the_old_file_and_no_temporary_on_error",
                                   _KS + "test_atomic_open_creates_nothing_on_error_when_there_was_no_file",
                                   "tests/test_kill_atomic.py"],
    "pipeline/formats/csvcells.py": ["tests/test_kill_csvcells.py", "tests/test_csvcells.py"],
    "pipeline/formats/profile.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_dialects.py", "tests/test_profile_units.py", "tests/test_profiles.py",
                                    "tests/test_profiles_dialects.py"],
    "pipeline/formats/dialects.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_dialects.py", "tests/test_profiles_dialects.py"],
    "pipeline/analysis/sampling.py": ["tests/test_kill_sampling.py"],   # the gap rule's home
    "pipeline/analysis/stepmeasure.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_stepmeasure.py", "tests/test_stepfit.py"],
    "pipeline/analysis/knee.py": ["tests/test_kill_seed4.py", "tests/test_kill_knee.py"] + [f"tests/test_knee.py::{t}" for t in (
        "test_the_flat_region_is_every_level_up_to_its_fraction_of_the_supply",
        "test_knee_table_keeps_sources_apart", "test_critical_pressure_ratio_eq2",
        "test_c_re_gauge_and_absolute", "test_c_r_in_interval_needs_both_bounds",
        "test_c_re_refuses_a_supply_not_above_ambient_or_no_ambient",
        "test_cross_check_columns_are_the_hinge_and_kneedle_of_the_levels",
        "test_level_abscissae_mean_and_se_of_the_measured_p_r0",
        "test_slowdown_rows_are_curve_knee_per_slowdown_with_unit_se_scale_when_no_design_knee",
        "test_knee_table_of_no_step_runs_is_empty_not_an_error",
        "test_simulator_step_sweep_knee_and_c_re",
        "test_curve_knee_interval_covers_the_curve_not_the_design",
        "test_c_re_of_slowdown_rises_with_s_and_names_the_primary",
        "test_design_advice_names_levels_when_the_design_is_too_coarse",
        "test_measured_p_r0_is_the_abscissa_with_its_error", "test_stage_writes_steps_and_knee",
        "test_stage_clean_exit_and_errors")],
    # the knee's other modules (knee.py's tables combine them; docs/mutation.md "knee"): their
    # own tests; test_knee.py's two emulated-sweep trials (60 s) are left out of the runs
    "pipeline/analysis/knee_params.py": [
        "tests/test_knee_params.py", "tests/test_kill_seed4.py",
        "tests/test_stage_imports.py::test_a_knee_fit_uses_lmfit_without_importing_matplotlib"],
    "pipeline/analysis/knee_methods.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_knee_methods.py", "tests/test_kill_knee.py"],
    "pipeline/analysis/knee_threshold.py": ["tests/test_kill_seed4.py", "tests/test_kill_knee.py"] + [f"tests/test_knee.py::{t}" for t in (
        "test_the_flat_region_is_every_level_up_to_its_fraction_of_the_supply",
        "test_threshold_knee_interpolates_between_levels",
        "test_straight_line_flat_curve_and_overlapping_points_have_no_knee",
        "test_censored_levels_stay_in_the_curve", "test_repeated_levels_use_the_spread_of_repeats",
        "test_censored_only_level_has_its_smallest_bound_and_no_se",
        "test_a_knee_not_found_is_not_an_open_interval",
        "test_a_censored_first_level_above_the_threshold_is_a_rise_from_the_first_point",
        "test_design_knee_interval_is_the_central_quantiles_of_the_level_draws",
        "test_curve_knee_interval_covers_the_curve_not_the_design",
        "test_knee_table_keeps_sources_apart")],
    "pipeline/analysis/kneecurve.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_knee.py"] + [f"tests/test_knee.py::{t}" for t in (
        "test_the_flat_region_is_every_level_up_to_its_fraction_of_the_supply",
        "test_monotone_curve_pieces_match_scipy",
        "test_curve_knee_interval_covers_the_curve_not_the_design",
        "test_c_re_of_slowdown_rises_with_s_and_names_the_primary",
        "test_design_advice_names_levels_when_the_design_is_too_coarse",
        "test_measured_p_r0_is_the_abscissa_with_its_error",
        "test_design_advice_for_a_fine_design_is_the_one_midpoint_for_a_coarse_one_the_quarters",
        "test_design_knee_is_the_first_level_when_its_raw_value_is_already_above_the_threshold")],
    "pipeline/analysis/stickslip.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_stickslip.py", "tests/test_stickslip.py"],
    "pipeline/analysis/airbalance.py": ["tests/test_kill_seed4.py", "tests/test_kill_seed3.py", "tests/test_kill_airbalance.py"],
    "pipeline/analysis/validate/insample.py": ["tests/test_kill_seed4.py", "tests/test_kill_insample.py"],
    "pipeline/analysis/validate/paper.py": ["tests/test_kill_seed4.py", _KS + "test_paper_verdict_uses_both_bounds_of_our_interval",
                                            _KS + "test_paper_verdict_without_interval_is_the_tolerance",
                                            "tests/test_kill_paper.py"],
}


# session 11 (helper "mut13"): the class tests of tests/test_kill_classes.py, each against an
# independent computation over many random inputs (docs/mutation.md, "Session 11")
_KC = "tests/test_kill_classes.py::"
MODULES['pipeline/analysis/kneecurve.py'] += [_KC + t for t in (
    'test_pchip_slopes_are_scipys_for_every_sign_pattern_and_two_to_seven_knots',
    'test_isotonic_fit_is_scipys_for_falling_rising_and_tied_values_with_any_weights',
    'test_monotone_curve_weights_are_inverse_variances_floored_at_a_thousandth_of_the_largest_se',
    'test_hermite_root_is_the_first_crossing_of_scipys_spline_on_random_monotone_segments',
    'test_curve_knee_is_the_scipy_curve_knee_with_the_same_monte_carlo_draws',
)]
# session 12 (lead): the curve knee's arithmetic moved into kneecurve_kernels.py (compiled with
# numba); kneecurve.py keeps curve_knee and thin wrappers: both are held by kneecurve's tests
MODULES["pipeline/analysis/kneecurve_kernels.py"] = list(MODULES["pipeline/analysis/kneecurve.py"]) + [
    "tests/test_kneecurve_kernels.py"]
MODULES['pipeline/analysis/knee_methods.py'] += [_KC + t for t in (
    'test_fit_knee_is_the_hinge_fit_written_again_by_a_loop_of_lstsq_fits',
    'test_kneedle_of_three_levels_and_of_a_curve_that_ends_where_it_began',
)]
MODULES['pipeline/analysis/knee_threshold.py'] += [_KC + t for t in (
    'test_levels_of_is_a_loop_over_the_levels_with_the_statistics_module',
    'test_threshold_knee_is_the_design_knee_written_again',
)]
MODULES['pipeline/analysis/knee_params.py'] += [_KC + t for t in (
    'test_a_params_class_built_without_values_is_the_packaged_defaults',
    'test_knee_params_check_takes_each_edge_and_refuses_just_past_it_naming_the_key',
)]
MODULES['pipeline/analysis/stickslip.py'] += [_KC + t for t in (
    'test_a_params_class_built_without_values_is_the_packaged_defaults',
    'test_stick_slip_params_check_takes_each_edge_and_refuses_just_past_it_naming_the_key',
    'test_schmitt_slow_is_a_sample_by_sample_state_machine',
    'test_rig_threshold_is_the_paper_one_unless_the_rig_cannot_arm_it_then_the_larger_scaling',
    'test_stroke_events_are_the_loop_over_the_strokes_samples',
)]
MODULES['pipeline/analysis/stepmeasure.py'] += [_KC + t for t in (
    'test_envelope_and_first_estimate_are_a_loop_over_the_samples',
    'test_noise_sd_is_scipys_normal_scaled_mad_of_the_second_differences_over_root_six',
)]
MODULES['pipeline/analysis/knee.py'] += [_KC + t for t in (
    'test_c_re_of_random_knees_is_eq_10_gauge_and_absolute_with_eq_2_and_its_interval_check',
    'test_level_abscissae_are_the_mean_measured_p_r0_per_level_with_its_se_by_a_loop',
)]
# the seed-5 survivors' tests (session 11, after the rate was recorded)
for _m in ("pipeline/analysis/knee.py", "pipeline/ingest/checks.py", "pipeline/formats/dialects.py",
           "pipeline/analysis/stepmeasure.py", "pipeline/analysis/knee_methods.py"):
    MODULES[_m] = MODULES[_m] + ["tests/test_kill_seed5.py"]

# session 12 (helper "mut14"): tests/test_kill_classes2.py, class tests of the weak modules of
# the seed-5 draw (docs/mutation.md "Session 12"); the whole file is fast (about 10 s)
for _m in ("pipeline/formats/plc_csv.py", "pipeline/formats/mcap_read.py",
           "pipeline/formats/profile.py", "pipeline/analysis/stepmeasure.py",
           "pipeline/analysis/stickslip.py"):
    MODULES[_m] = MODULES[_m] + ["tests/test_kill_classes2.py"]

_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
             ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
             ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
             ast.FloorDiv: ast.Div, ast.Pow: ast.Mult, ast.Mod: ast.FloorDiv}


@dataclass(frozen=True)
class Mutant:
    path: str
    index: int          # which node of the walk (stable for one source text)
    line: int
    what: str
    source: str = ""    # the mutated line as written (stripped): how EQUIVALENT finds it
    occurrence: int = 0  # how many earlier lines of the file read the same (stripped)


#: mutants no test can kill: (module, what changed, the line as written) -> why, or, where the
#: same text stands on several lines of the module, (module, what, line, occurrence) with
#: occurrence 0 for the first such line (a 3-key of such a line is refused by
#: tests/test_kill_mutate.py). They are not run; the kill rate is killed / (drawn -
#: equivalent). docs/mutation.md explains each.
EQUIVALENT: dict[tuple[str, str, str], str] = {
    ("pipeline/formats/plc_csv.py", "0.0 -> 1.0", '"valve": (1.0, 1.0, 0.0),'):
        "valve is parsed on the integer path, which never applies the unit's offset",
    ("pipeline/formats/plc_csv.py", "Lt -> LtE", "if cut < hi:"):
        "at cut == hi the search for a line end returns hi either way",
    ("pipeline/formats/plc_csv.py", "Mult -> Div",
     "if (int(np.count_nonzero(seps)) == lines * self.n_seps"):
        "only chooses the quick row count; the exact count it falls back to gives the same rows",
    ("pipeline/formats/atomic.py", "0 -> 1", "mask = os.umask(0)"):
        "the umask is read and put back at once: the value set in between is never used",
    ("pipeline/formats/atomic.py", "1 -> 2", "while block := fh.read(1 << 20):"):
        "the read block size does not change the digest",
    ("pipeline/formats/atomic.py", "20 -> 21", "while block := fh.read(1 << 20):"):
        "the read block size does not change the digest",
    # the seed-1 draw (docs/mutation.md "A fresh draw ... session 8", judged in session 9)
    ("pipeline/analysis/validate/insample.py", "return value -> None", "return False", 0):
        "wanted()'s result is only tested by `if wanted(e)` in the comprehension: None is falsy",
    ("pipeline/formats/csvcells.py", "Eq -> NotEq",
     "if df[col].dtype == object or pd.api.types.is_string_dtype(df[col].dtype):"):
        "is_string_dtype(object) is True, so object columns still map; other columns now map "
        "unquote_cell too, which returns a non-str unchanged (dtype kept: int, float, bool, "
        "datetime, nullable, category checked)",
    ("pipeline/formats/mcap_read.py", "Mult -> Div",
     "_AHEAD_BYTES = 64 * 2**20  # decompressed chunks in flight at most (threads > 1)"):
        "a read-ahead bound: chunks still leave the queue in file order, fewer are decompressed "
        "ahead (slower with threads > 1, the same run)",
    ("pipeline/formats/mcap_read.py", "64 -> 65",
     "_AHEAD_BYTES = 64 * 2**20  # decompressed chunks in flight at most (threads > 1)"):
        "a read-ahead bound: chunks still leave the queue in file order (the same run)",
    ("pipeline/formats/mcap_read.py", "Gt -> GtE", "if pos + 9 + length > end and op in _NAMES:"):
        "_damaged is called only for stop > end or an opcode not in _NAMES: stop == end with "
        "op in _NAMES never reaches it",
    ("pipeline/formats/plc_csv.py", "Sub -> Add", 'nl = data.find(b"\\n", cut - 1, hi)'):
        "the line-end search starts 2 bytes later: each piece still ends after a line end (or "
        "at hi), only where the body is cut moves; rows do not depend on it (200 random files, "
        "pieces of 1-60 bytes, the same run and notes)",
    ("pipeline/ingest/checks.py", "0 -> 1", "if not np.all(dt > 0):", 0):
        "the block entered with dt > 1 fails: all times differ, so no sample repeats one "
        "(_duplicates needs the same time) and the second check, dt > 0, passes; nothing changes",
    # the seed-2 draw (session 9), judged after the run
    ("pipeline/analysis/knee.py", "False -> True", "knee_from_censored=False,"):
        "the row's first value; every row is then updated with tk.from_censored (knee_table)",
    ("pipeline/analysis/knee_methods.py", "1e-300 -> 1.1000000000000002e-300",
     "inside = ((rss - rss_min) / max(rss_min, 1e-300) * dof <= f_crit) & valid"):
        "a floor for rss_min == 0 (a perfect fit): with either floor only cells of rss 0 (or "
        "below 1e-299) are inside; no grid rss lies between the two thresholds",
    ("pipeline/analysis/knee_methods.py", "Gt -> GtE",
     "if t_slope > t_ppf(1 - params.test_alpha, n - 2):"):
        "a tie of the line slope's t statistic with the t quantile (continuous; an infinite t "
        "is above it either way)",
    ("pipeline/analysis/kneecurve_kernels.py", "Gt -> GtE", "while top > 0 and vals[top - 1] > vals[top]:"):
        "pooling equal neighbours: the isotonic fit is unique, so only the rounding changes "
        "(20000 random fits with ties: 234 differ, by < 4e-16 relative)",
    ("pipeline/analysis/stickslip.py", "Gt -> GtE",
     "frac = x / stroke_m if direction > 0 else 1.0 - x / stroke_m"):
        "direction is +1 or -1; at 0 nothing is armed (direction * v > high >= threshold > 0), "
        "so the travel fraction is never used",
    ("pipeline/analysis/stickslip.py", "0 -> 1", "bounds = np.concatenate([[0], change, [cand.size]])"):
        "cand[0] is never slow (the armed sample is faster than high), so a first bound of 1 "
        "only adds an empty interval [1, 1) when cand[1], dropped by min_duration_s > 0 "
        "(StickSlipParams.check)",
    ("pipeline/analysis/stepmeasure.py", "1e-13 -> 1.1000000000000001e-13",
     "if abs(step) < 1e-13 * max(1.0, abs(s_hi - s_lo)):"):
        "the stop is tested after the step is applied: a Newton step below 1.1e-13 of the "
        "window leaves the root within an ulp of where one more step puts it (8201 random "
        "rising roots of degree 1-3: 9 differ, by < 1e-16 of the window)",
    ("pipeline/formats/plc_csv.py", "0.0 -> 1.0",
     'units = {"t_ns": (1e6 if factors["t_ns"][0] == "ms" else NS_PER_S, 1.0, 0.0),'):
        "t_ns is parsed on the integer path (np.rint of the scaled value), which never applies "
        "the unit's offset",
    ("pipeline/formats/csvcells.py", "0 -> 1", "marker = cut_marker(0)"):
        "only the marker's length is used (to size the kept text): 0 and 1 are one digit each",
    ("pipeline/ingest/checks.py", "Gt -> GtE",
     "if not (np.fmin.reduce(col) < 0 or np.fmax.reduce(col) > params.max_abs_pressure_pa):"):
        "a pressure equal to max_abs_pressure_pa enters the block, whose masks (col < 0, "
        "col > max) are strict: nothing is appended",
    # the seed-3 draw (session 9, helper "mut11"), judged after the run
    ("pipeline/formats/plc_csv.py", "1.0 -> 1.1", "if div != 1.0:"):
        "div is 1000.0 (mm) or 1.0 (the units table in read_plc_csv): dividing by 1.0 is exact, "
        "and no unit divides by 1.1",
    ("pipeline/formats/plc_csv.py", "Lt -> LtE", "cut = hi if nl < 0 else nl + 1"):
        "nl is -1 or >= cut - 1 >= lo >= the body's start, after the header line (> 0): never 0",
    ("pipeline/analysis/stickslip.py", "1 -> 2",
     "last = np.where(decisive, np.arange(s.size), -1)"):
        "-1 and -2 both mean 'no decisive sample yet': the running max keeps any later index "
        "(>= 0), and it is read only through `last >= 0` and `np.maximum(last, 0)`",
    ("pipeline/analysis/stepmeasure.py", "Lt -> LtE", "if ratio(mid) < target:"):
        "a tie ratio(mid) == target makes mid the root (the ratio rises with phi): either half "
        "keeps it, so the answer moves within the last bracket, 0.95 / 2**40 < 1e-12",
    ("pipeline/analysis/knee_threshold.py", "0 -> 1", "n_censored_levels: int = 0"):
        "every ThresholdKnee(...) (all in threshold_knee; no other module makes one) passes "
        "n_censored_levels (n_cen or **base): the default is never used",
    ("pipeline/analysis/kneecurve_kernels.py", "Add -> Sub", "ks[i] = ki + u[i] * abs(ki - kci)"):
        "u is uniform on [-1, 1] (symmetric): ki - u w has the law of ki + u w, so the interval "
        "is a Monte Carlo quantile of the same distribution (as another rng seed gives)",
    ("pipeline/analysis/knee_methods.py", "LtE -> Lt", "if dof <= 0:"):
        "the one caller, fit_knee, returns early when n - 4 < 1, so dof = n - 4 is never 0",
    # the seed-2 and seed-3 survivors left unjudged in session 9 (session 10, helper "mut12")
    ("pipeline/analysis/knee.py", "True -> False", "deterministic=True)"):
        "deterministic_knee reads only tk.status of this threshold_knee call, and threshold_knee "
        "returns every status but ok before its `if not deterministic` draws (status ok after "
        "them either way): False only adds the interval draws (slower, the same knee)",
    # the seed-4 draw (session 10, helper "mut12"), judged after its rate was recorded
    ("pipeline/analysis/knee.py", "1.0 -> 1.1",
     "draws=params.interval_draws, confidence=params.confidence, se_scale=1.0,"):
        "deterministic_knee's curve_knee call passes rng=None and deterministic=True: curve_knee "
        "reads se_scale only inside `if not deterministic and rng is not None` (the draws)",
    ("pipeline/analysis/knee_methods.py", "LtE -> Lt",
     'if out.success and rss_fit <= rss[i_best] and v["s2"] > v["s1"]:'):
        "a tie of lmfit's rss with the grid cell's: both are least-squares hinges of the same "
        "rss, and which one is kept is a convention (the seed-5 survivor, session 11, lead; "
        "its `and` -> `or` is killed by tests/test_kill_seed5.py)",
    ("pipeline/analysis/knee_methods.py", "LtE -> Lt",
     "inside = ((rss - rss_min) / max(rss_min, 1e-300) * dof <= f_crit) & valid"):
        "a tie of a grid cell's profile F statistic with the F quantile (continuous); the best "
        "cell, whose statistic is 0, is set inside on the next line either way",
    ("pipeline/analysis/kneecurve_kernels.py", "Gt -> GtE", "if ji > 0:"):
        "at ji == 0 crossings returns ki = kci = pi[0] (its `if j == 0` line), so "
        "ki + u * abs(ki - kci) is pi[0] + 0.0, the value of the other branch",
    ("pipeline/formats/mcap_read.py", "4 -> 5",
     "while queue and (pool is None or ahead > _AHEAD_BYTES or len(queue) > 4 * threads):"):
        "a read-ahead bound (as _AHEAD_BYTES): chunks still leave the queue in file order, one "
        "more per thread waits decompressed (memory, not the run)",
    ("pipeline/formats/dialects.py", "0 -> 1",
     'channels["valve"] = Channel(specs["valve"], np.zeros(0))'):
        "a placeholder: with columns.valve.derive (motion) build_logrun (rigmap.py) derives the "
        "valve from x_m and never reads this channel's values (a channel without its own times "
        "passes the per-channel join unread)",
    ("pipeline/analysis/stickslip.py", "False -> True", "for r in strokes.itertuples(index=False):"):
        "the loop reads the stroke rows by name only (direction, i_start, i_end, stroke): "
        "index=True adds an Index field first, which nothing reads",
    # session 11 (helper "mut13"): kneecurve mutants of the class tests' population, judged
    ('pipeline/analysis/kneecurve_kernels.py', 'Mult -> Div', 'if _sign(m[i]) * _sign(m[i + 1]) > 0:'):
        "sign(a) / sign(b) differs from sign(a) * sign(b) only where sign(b) is 0 (one slope 0): +-inf or nan, and where the mutant then takes the harmonic mean it is (w1 + w2) / (w1 / m0 + w2 / 0) = 0, the original's 0",
    ('pipeline/analysis/kneecurve_kernels.py', 'Gt -> GtE', 'if v[i] > thr:'):
        'a raw level exactly at the threshold: the chord knee is that level either way (frac 0 from it, or frac 1 onto it); with no raw level above, no isotonic value is above either (they are weighted means of the raw values) and _crossings returned before',
    ('pipeline/analysis/kneecurve_kernels.py', 'Gt -> GtE', 'if _sign(m0) != _sign(m1) and abs(e) > abs(3 * m0):'):
        "at |e| == |3 m0| (e has m0's sign, else 0 was returned above) the mutant returns 3 * m0, which equals e",
    ('pipeline/analysis/kneecurve_kernels.py', 'Gt -> GtE', 'if se[i] > 0:'):
        "se >= 0 is also true when every se is 0; the weights are then 1 / (1e-9)^2 for every level, equal weights as the original's np.ones (only the rounding changes)",
    ('pipeline/analysis/kneecurve_kernels.py', '1.0 -> 1.1', 'w[i] = 1.0 / (s * s)'):
        'every weight times 1.1: the isotonic fit (weighted means of pooled blocks) does not change with a common factor of the weights (only its rounding)',
    ('pipeline/analysis/kneecurve_kernels.py', '1 -> 2', 'return math.nan, math.nan, -1, thr, flat_lvl'):
        'j -1 -> -2 when the curve never crosses: every caller tests j < 0 (curve_knee) or ji > 0 / ji < 0 (draw_knees), never the value',
    ('pipeline/analysis/kneecurve.py', 'Sub -> Add', 'lo, hi = min(lo, k - 0.0), max(hi, k)'):
        'k - 0.0 and k + 0.0 are the same float',
    ('pipeline/analysis/knee_threshold.py', '16 -> 17', '@functools.lru_cache(maxsize=16)'):
        "the size of _z's cache (one entry per confidence): a larger cache gives the same quantiles",
    ('pipeline/analysis/knee_threshold.py', 'Gt -> GtE', 'spread = float(np.std(yy, ddof=1)) / math.sqrt(k) if k > 1 else 0.0'):
        "k == 1: np.std(ddof=1) of one value is NaN, and max(own, NaN) is own, the original's max(own, 0.0) (own >= 0)",
    ('pipeline/analysis/knee_threshold.py', '1 -> 2', 'return math.nan, -1, thr, flat_lvl'):
        'j -1 -> -2 when no level crosses: threshold_knee tests j < 0, the draws read only the knee (NaN)',
    # the seed-5 draw (session 11, helper "mut13"), judged after its rate was recorded
    ('pipeline/formats/plc_csv.py', '1.0 -> 1.1', 'np.multiply(values, mul, out=dst) if mul != 1.0 else np.copyto(dst, values)'):
        'with mul == 1.0 the mutant multiplies by 1.0, which gives the same floats as the copy; no unit factor is 1.1 (TIME_UNITS, POSITION_UNITS, PRESSURE_UNITS: 1e-3, 1, 1e3, 1e5, 1e6), so the copy is never taken instead of a product',
    # session 12 (helper "mut14"): a seed-5 survivor left unjudged in session 11
    ("pipeline/formats/plc_csv.py", "1.0 -> 1.1",
     'units = {"t_ns": (1e6 if factors["t_ns"][0] == "ms" else NS_PER_S, 1.0, 0.0),'):
        "the time's divisor: t_ns is parsed on the integer path of _parse_into (np.rint(values "
        "* mul)), which unpacks div but never reads it (as the offset 0.0 of this line)",
    # the seed-6 draw (session 12, helper "mut14"), judged after its rate was recorded
    ("pipeline/formats/plc_csv.py", "2 -> 3", "DEFAULT_THREADS = 2"):
        "the default thread count of read_plc_csv: _pmap returns the slices' results in order and "
        "each slice is parsed into its own preallocated rows, so 3 threads give the same LogRun "
        "(columns, damage notes in file order, errors of the first bad slice)",
}


def equivalent_key(m: Mutant) -> tuple | None:
    """The EQUIVALENT key that names `m`, or None."""
    for key in ((m.path, m.what, m.source), (m.path, m.what, m.source, m.occurrence)):
        if key in EQUIVALENT:
            return key
    return None


def is_equivalent(m: Mutant) -> bool:
    return equivalent_key(m) is not None


def _is_docstring(node: ast.AST, parents: dict) -> bool:
    p = parents.get(node)
    return isinstance(p, ast.Expr) and isinstance(node, ast.Constant) and isinstance(node.value, str)


def _mutations(tree: ast.AST):
    """Yield (node index, line, description, apply) for every mutation site of the tree.

    `apply(node)` changes the node in place; the walk order is deterministic, so the index
    finds the same node again in a fresh parse of the same text."""
    parents = {c: p for p in ast.walk(tree) for c in ast.iter_child_nodes(p)}
    for i, node in enumerate(ast.walk(tree)):
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Compare):
            for k, op in enumerate(node.ops):
                new = _CMP_SWAP.get(type(op))
                if new is not None:
                    def apply(n, k=k, new=new):
                        n.ops[k] = new()
                    yield i, line, f"{type(op).__name__} -> {new.__name__}", apply
        elif isinstance(node, ast.BinOp):
            new = _BIN_SWAP.get(type(node.op))
            if new is not None:
                def apply(n, new=new):
                    n.op = new()
                yield i, line, f"{type(node.op).__name__} -> {new.__name__}", apply
        elif isinstance(node, ast.BoolOp):
            new = ast.Or if isinstance(node.op, ast.And) else ast.And
            def apply(n, new=new):
                n.op = new()
            yield i, line, f"{type(node.op).__name__} -> {new.__name__}", apply
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            def apply(n):
                n.op = ast.UAdd()   # `+x` of a bool is its int: truthiness kept, `not` dropped
            yield i, line, "not dropped", apply
        elif isinstance(node, ast.Constant) and not _is_docstring(node, parents):
            v = node.value
            if isinstance(v, bool):
                def apply(n):
                    n.value = not n.value
                yield i, line, f"{v} -> {not v}", apply
            elif isinstance(v, int) and not isinstance(p := parents.get(node), ast.Subscript):
                def apply(n):
                    n.value = n.value + 1
                yield i, line, f"{v} -> {v + 1}", apply
            elif isinstance(v, float):
                def apply(n):
                    n.value = n.value * 1.1 if n.value else 1.0
                yield i, line, f"{v!r} -> {v * 1.1 if v else 1.0!r}", apply
        elif isinstance(node, ast.Return) and node.value is not None \
                and not (isinstance(node.value, ast.Constant) and node.value.value is None):
            def apply(n):
                n.value = ast.Constant(None)
            yield i, line, "return value -> None", apply


def enumerate_mutants(path: str) -> list[Mutant]:
    text = (ROOT / path).read_text()
    lines = text.splitlines()
    tree = ast.parse(text)
    stripped = [ln.strip() for ln in lines]
    seen: dict[str, int] = {}
    occurrence = []
    for ln in stripped:
        occurrence.append(seen.get(ln, 0))
        seen[ln] = occurrence[-1] + 1
    return [Mutant(path, i, line, what, stripped[line - 1] if 0 < line <= len(lines) else "",
                   occurrence[line - 1] if 0 < line <= len(lines) else 0)
            for i, line, what, _ in _mutations(tree)]


def mutated_source(m: Mutant, text: str | None = None) -> str:
    """The module's source `text` (default: the real tree's file) with mutant `m` applied.

    Raises RuntimeError when `text` no longer holds `m` at its index (the file was edited
    after the draw): a mutant applied to another node would be counted under a wrong name."""
    tree = ast.parse((ROOT / m.path).read_text() if text is None else text)
    for i, line, what, apply in _mutations(tree):
        if i == m.index:
            if (line, what) != (m.line, m.what):
                raise RuntimeError(f"{m.path} changed since the draw: node {i} is now "
                                   f"{line} {what}, not {m.line} {m.what}")
            nodes = list(ast.walk(tree))
            apply(nodes[i])
            break
    else:
        raise RuntimeError(f"{m.path} changed since the draw: no mutation site {m.index}")
    return ast.unparse(ast.fix_missing_locations(tree))


def _scratch_copy(dst: Path) -> None:
    def ignore(_d, names):
        return {n for n in names if n in {".venv", ".git", "processed", "reports", ".dvc",
                                          "__pycache__", ".pytest_cache", ".hypothesis"}}
    shutil.copytree(ROOT, dst, ignore=ignore, symlinks=True)


def _pytest(tests: list[str], work: Path, timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
         "-p", "no:randomly", *tests],
        cwd=work, capture_output=True, timeout=timeout_s, text=True,
        env={**_env(), "PYTHONPATH": str(work), "PYTHONDONTWRITEBYTECODE": "1"})


def baseline_failure(tests: list[str], work: Path, timeout_s: float) -> str:
    """'' if `tests` pass on the unmutated copy `work`, else the end of pytest's output."""
    missing = [t for t in tests if not (work / t.split("::")[0]).exists()]
    if missing:
        return f"no such test file(s): {missing}"
    try:
        proc = _pytest(tests, work, timeout_s)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:.0f} s"
    return "" if proc.returncode == 0 else (proc.stdout + proc.stderr)[-2000:]


def run_mutant(m: Mutant, tests: list[str], work: Path, timeout_s: float) -> tuple[str, float]:
    target = work / m.path
    original = target.read_text()
    t0 = time.perf_counter()
    try:
        # the unparsed original first: a mutant differs from it in one node, not in layout;
        # made from the scratch copy's text (the source the draw was made from), not the tree
        target.write_text(mutated_source(m, original))
        proc = _pytest(tests, work, timeout_s)
        outcome = "survived" if proc.returncode == 0 else "killed"
    except subprocess.TimeoutExpired:
        outcome = "killed (timeout)"
    finally:
        target.write_text(original)
    return outcome, time.perf_counter() - t0


def _env() -> dict:
    import os
    return dict(os.environ)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", help="a key of MODULES (repeatable)")
    ap.add_argument("--max-per-module", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=300.0,
                    help="seconds per mutant at least (3 x the module's unmutated run if longer)")
    ap.add_argument("--jobs", type=int, default=2, help="mutants run at once (one copy each)")
    ap.add_argument("--target", type=float, default=0.90)
    ap.add_argument("--list", action="store_true", help="list the mutants drawn and stop")
    ap.add_argument("--only", action="append", metavar="PATH:LINE",
                    help="of the mutants drawn, run only those at this line (repeatable): "
                         "to run a survivor again after a test was added for it")
    args = ap.parse_args(argv)
    modules = args.module or list(MODULES)
    unknown = [m for m in modules if m not in MODULES]
    if unknown:
        ap.error(f"unknown module {unknown}; known: {list(MODULES)}")

    drawn: list[Mutant] = []
    for path in modules:
        ms = enumerate_mutants(path)
        # one generator per module: a module draws the same mutants alone or with others
        rng = random.Random(f"{args.seed}:{path}")
        pick = sorted(rng.sample(ms, min(args.max_per_module, len(ms))), key=lambda m: m.index)
        print(f"{path}: {len(ms)} mutation sites, {len(pick)} drawn", flush=True)
        drawn += pick
    if args.only:
        wanted = set(args.only)
        drawn = [m for m in drawn if f"{m.path}:{m.line}" in wanted]
        print(f"--only: {len(drawn)} of the drawn mutants", flush=True)
    if args.list:
        for m in drawn:
            print(f"  {m.path}:{m.line}  {m.what}")
        return 0

    # a SIGTERM (kill PID) stops the lanes after their running mutant and unwinds like Ctrl-C,
    # so the scratch copies are removed
    stop = threading.Event()

    def on_term(*_):
        stop.set()
        sys.exit(143)
    signal.signal(signal.SIGTERM, on_term)
    results: dict[Mutant, str] = {}
    with tempfile.TemporaryDirectory(prefix="aircap-mutate-") as tmp:
        works = []
        for j in range(max(1, args.jobs)):
            w = Path(tmp) / f"w{j}"
            _scratch_copy(w)
            works.append(w)
        # the unmutated tree must pass each module's tests, else every mutant would count as
        # killed (a missing test file, a test that fails anyway); how long they take sets the
        # module's timeout (3 x, at least --timeout), so a slow machine is not a kill
        paths = list(dict.fromkeys(m.path for m in drawn))
        timeouts: dict[str, float] = {}

        def base(i_path):
            i, path = i_path
            t0 = time.perf_counter()
            failed = baseline_failure(MODULES[path], works[i % len(works)], 3 * args.timeout)
            return path, failed, time.perf_counter() - t0
        with ThreadPoolExecutor(len(works)) as pool:
            for path, failed, secs in pool.map(base, enumerate(paths)):
                if failed:
                    print(f"{path}: its tests fail without a mutant, nothing is counted:\n"
                          f"{failed}", file=sys.stderr)
                    return 2
                timeouts[path] = max(args.timeout, 3 * secs)
                print(f"  baseline {secs:6.1f} s  {path} (timeout {timeouts[path]:.0f} s)",
                      flush=True)
        # each copy takes every jobs-th mutant in turn, so no two mutants share a copy at once
        equivalent = [m for m in drawn if is_equivalent(m)]
        for m in equivalent:
            results[m] = "equivalent"
            print(f"  {'equivalent':17s} {0.0:6.1f} s  {m.path}:{m.line}  {m.what}", flush=True)
        to_run = [m for m in drawn if not is_equivalent(m)]

        def lane(j: int) -> None:
            for m in to_run[j::len(works)]:
                if stop.is_set():
                    return
                outcome, secs = run_mutant(m, MODULES[m.path], works[j], timeouts[m.path])
                results[m] = outcome
                print(f"  {outcome:17s} {secs:6.1f} s  {m.path}:{m.line}  {m.what}", flush=True)
        with ThreadPoolExecutor(len(works)) as pool:
            list(pool.map(lane, range(len(works))))

    print("\nmodule                                    killed / run (equivalent)  rate   95 % CI")
    worst = 1.0
    total_k = total_n = 0
    for path in modules:
        rs = [o for m, o in results.items() if m.path == path]
        n_eq = sum(o == "equivalent" for o in rs)
        k = sum(o.startswith("killed") for o in rs)
        n = len(rs) - n_eq
        total_k, total_n = total_k + k, total_n + n
        lo, hi = clopper_pearson(k, n)
        rate = k / n if n else float("nan")
        worst = min(worst, rate) if n else worst
        print(f"{path:45s} {k:4d} / {n:<4d} ({n_eq:2d})  {rate:5.2f}  [{lo:.2f}, {hi:.2f}]")
    lo, hi = clopper_pearson(total_k, total_n)
    print(f"{'all':45s} {total_k:6d} / {total_n:<6d} {total_k / max(total_n, 1):5.2f}  "
          f"[{lo:.2f}, {hi:.2f}]")
    survivors = sorted((m for m, o in results.items() if o == "survived"),
                       key=lambda m: (m.path, m.line))
    if survivors:
        print("\nsurvivors:")
        for m in survivors:
            print(f"  {m.path}:{m.line}  {m.what}")
    eq = sorted((m for m, o in results.items() if o == "equivalent"),
                key=lambda m: (m.path, m.line))
    if eq:
        print("\nequivalent (not run):")
        for m in eq:
            print(f"  {m.path}:{m.line}  {m.what}: {EQUIVALENT[equivalent_key(m)]}")
    return 1 if worst < args.target else 0


if __name__ == "__main__":
    raise SystemExit(main())
