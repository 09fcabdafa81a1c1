model:
  # The paper's model (pipeline/model). Every parameter, its default and its reason: docs/model.md.
  # Pressures in Pa; supply pressures are read as gauge (supply_reference). Sets inherit from `base`.
  parameter_set: paper-figures     # the set `aircap simulate` uses unless told otherwise
  sets:
    table1: {}                     # Table 1 literally; the open choices at their minimal values
    paper-figures:                 # reproduces the paper's simulation figures (docs/model.md)
      base: table1
      supply_Av_m2: 6.0e-6         # supply path wider than Table 1's expiration (exhaust) area
      dead_volume_a_m3: 3.0e-5     # cushion + port + valve hose, each chamber
      dead_volume_b_m3: 3.0e-5
      hose_volume_r_m3: 2.0e-4     # non-return valves, fittings and hose to the reservoir
    emulated:                      # the synthetic "experiment" in raw/: friction and asymmetry
      base: paper-figures
      exhaust_Av_b_m2: 2.1e-6      # extending ~0.34 m/s, retracting ~0.30 m/s (paper, Fig. 10)
      exhaust_Av_a_m2: 1.85e-6
      coulomb_extend_n: 12.0
      coulomb_retract_n: 22.0
      static_extend_n: 20.0
      static_retract_n: 32.0
      stribeck_velocity_m_s: 0.02
      valve_delay_s: 0.002         # MHE2 fast-switching valves: 2 ms (paper, section 3)
    emulated-stickslip:            # resumed stick-slip before the stall (docs/model.md): tests only
      base: emulated
      supply_Av_m2: 1.5e-6         # supply path narrower than the exhaust ("meter-in")
      B_kg_s: 5.0                  # less viscous friction than Table 1's 20 kg/s
      coulomb_extend_n: 20.0
      coulomb_retract_n: 36.0
      static_extend_n: 30.0        # breakaway 1.5 x Coulomb
      static_retract_n: 54.0
      stribeck_velocity_m_s: 0.005

simulate:
  sample_rate_hz: 1000.0           # the virtual rig's logging rate
  started_at: "2026-12-01T08:00:00+00:00"   # fixed start of simulated runs (deterministic files)
  samples_per_block: 1000          # samples per RigBlock message
  scenarios:
    cyclic-atmosphere: {experiment: cyclic, exhaust: atmosphere, period_s: 6.0, t_end_s: 36.0}
    cyclic-reservoir: {experiment: cyclic, exhaust: reservoir, period_s: 6.0, t_end_s: 36.0}
    step-sweep:
      experiment: step
      exhaust: reservoir
      t_end_s: 3.0
      supply_gauge_pa: [4.0e+5, 5.0e+5, 6.0e+5]
      reservoir_initial_gauge_pa: [0.0, 0.5e+5, 1.0e+5, 1.5e+5, 2.0e+5, 2.5e+5, 3.0e+5, 3.5e+5, 4.0e+5]

fit:
  # step-response fits (pipeline/analysis/stepfit.py); times s, positions m
  step:
    pre_step_s: 0.05         # samples this long before the step enter the fit (pin x0)
    window_s: 0.0            # fit window after the step; 0 = to the end of the run
    theta_max_s: 1.0         # bounds of dead time and time constant
    tau_min_s: 0.001
    tau_max_s: 10.0
    confidence: 0.95
    phi_max: 0.999           # clip of the residual lag-1 autocorrelation
    phi_systematic: 0.995    # raw lag-1 autocorrelation above this flags systematic_residuals
    t63_tolerance_s: 0.02    # flag |tau_c - t63| above both of these
    t63_tolerance_rel: 0.15
    reach_fraction: 0.9      # travel / stroke below which a run did not reach the end
    settle_s: 0.1            # the last settle_s must move slower than settle_speed_m_s
    settle_speed_m_s: 0.01
    r2_min: 0.95
  # knee of tau_c(p_r0) per supply pressure (pipeline/analysis/knee.py)
  knee:
    min_points: 5            # distinct p_r0 levels a curve needs
    grid_step_pa: 1000.0     # profile resolution over the knee location
    confidence: 0.95
    test_alpha: 0.05         # knee-existence (sup-F) test level
    null_draws: 999          # Monte Carlo draws of the test's null
    seed: 20261213
  kappa: 1.4                 # heat capacity ratio for C_r of eq. 2

ingest:
  # checks of pipeline/ingest (see docs/ingest.md); positions m, pressures absolute Pa, times s
  position_tolerance_m: 0.01   # x_m may lie this far outside [0, stroke_m]
  position_limit_m: 2.0        # |x_m| limit when a run has no stroke_m
  max_abs_pressure_pa: 5.0e+6  # absolute pressure above this is impossible (wrong unit?)
  gauge_check_fraction: 0.5    # vented chamber median below this x p_atm: gauge taken as absolute
  gap_factor: 3.0              # an interval > gap_factor x median interval is a gap
  max_dropout_fraction: 0.05   # more missing values than this in a signal column: rejected
  min_samples: 50              # shorter runs are rejected ("shorter than one stroke")
  min_duration_s: 0.5
  threads: 2                   # threads per file: MCAP chunk decompression, PLC CSV slices

emulate:
  # `aircap emulate --out raw/emulated` wrote the synthetic experiment logs in raw/ (SYNTHETIC:
  # simulator with friction + sensor noise, source=emulated). Changing this block changes what
  # the command writes, not raw/ itself: raw/ is input and only a person replaces it.
  parameter_set: emulated
  seed: 20261212
  rig_id: emu-01
  started_at: "2026-12-12T03:00:00+01:00"
  sensor:
    position_noise_m: 0.2e-3          # potentiometer noise, rms (issue 2)
    position_full_scale_m: 0.35       # potentiometer range = stroke
    pressure_noise_pa: 300.0          # transducer noise, rms
    pressure_full_scale_gauge_pa: 1.0e+6
    adc_counts: 6000                  # CP1W-MAD11 resolution, 1/6000 of full scale
  runs:
    - {scenario: cyclic-atmosphere, format: mcap-block, sample_rate_hz: 500.0}
    - {scenario: cyclic-reservoir, format: mcap-sample, sample_rate_hz: 200.0}
    - {scenario: step-sweep, supply_gauge_pa: 4.0e+5, format: mcap-block, sample_rate_hz: 500.0}
    - {scenario: step-sweep, supply_gauge_pa: 5.0e+5, format: plc-csv, sample_rate_hz: 500.0}
    - {scenario: step-sweep, supply_gauge_pa: 6.0e+5, format: mcap-sample, sample_rate_hz: 500.0}
    - {scenario: cyclic-reservoir, format: mcap-block, sample_rate_hz: 1000.0, damage: truncate}
    - {scenario: cyclic-atmosphere, format: plc-csv, sample_rate_hz: 100.0, damage: unknown-unit}
    # a second rig whose supply line is restricted (model set emulated-stickslip, docs/model.md):
    # the capture run slows, sticks and slips 7 times, then stalls
    - {scenario: cyclic-reservoir, format: mcap-block, sample_rate_hz: 1000.0,
       parameter_set: emulated-stickslip, rig_id: emu-02}

kinematics:
  # velocity, strokes, stick-slip (pipeline/analysis/{velocity,strokes,stickslip}.py; definitions
  # and the measured choice of method: docs/kinematics.md). Times s, frequencies Hz, speeds m/s.
  velocity:
    cutoff_hz: 8.0           # -3 dB point of the zero-phase Butterworth low-pass
    filter_order: 2          # order of one pass (forward + backward doubles it)
    break_window_s: 0.04     # line fits either side of a candidate velocity break
    break_jump_m_s: 0.12     # slope change that makes a break (end-stop impacts, sticks)
    edge_fit_s: 0.05         # line fitted at each piece end to pad it
    gap_factor: 1.5          # a time step > gap_factor x median step is a gap
    gap_margin_s: 0.05       # samples this close to a gap or dropout are flagged
    still_v_m_s: 0.02        # still period: |v| below this ...
    still_min_s: 0.2         # ... for at least this long (velocity noise floor)
  strokes:
    full_fraction: 0.9       # full stroke: travel >= 90 % of stroke_m
    end_tolerance_fraction: 0.03   # reached the end: within 3 % of stroke_m of it
    band: [0.05, 0.95]       # mid-stroke band (mean velocity)
    pressure_window_s: 0.02  # p_r at stroke start/end: median over this window
    gas_constant_j_kg_k: 287.0     # captured mass, isothermal: V_r dp_r / (R T)
    temperature_k: 293.0
  stick_slip:
    threshold_m_s: 0.07      # paper: "stick-slip motion, when the piston velocity is less than 0.07 m/s"
    hysteresis_m_s: 0.02     # slow until |v| > threshold + hysteresis
    min_duration_s: 0.02     # shortest event
    band: [0.05, 0.95]       # judged only between 5 % and 95 % of the stroke

report:
  # the reviewers' report (pipeline/report, docs/reports.md): layout only, no analysis choices
  title: "aircap: capture of cylinder exhaust air: analysis report"
  page_size: A4                  # A4, A3, letter, legal
  figure_width_in: 6.5           # fits A4 with 13 mm margins
  figure_height_in: 3.0
  font_size_pt: 9.0
  max_trace_points: 2000         # traces decimated to this many points per line (SVG size)
  step_supply_gauge_pa: 5.0e+5   # supply pressure of the step-response figure (gauge)
  run_figures: true              # a small position/velocity figure per cyclic run
  generated_by: aircap report
  gas_constant_j_kg_k: 287.0     # R, T of the supplied-air estimate (paper, Table 1)
  temperature_k: 293.0
  air_balance_tolerance_rel: 0.15  # captured/supplied within 1 +- this: the supplied-air estimate
                                   # neglects dead volumes and the rod (biased low)
  pdf_max_table_rows: 40         # the PDF appendix's longest table (flagged rows first; HTML: all)
  pdf_max_run_sections: 6        # run detail sections in the PDF appendix (problems first; HTML: all)
  pdf_max_hash_rows: 10          # file hashes per provenance list in the PDF (HTML: all)

nightly:
  # the scheduled job (pipeline/nightly, docs/nightly.md); times as named, paths in the project
  raw_subdir: raw/nightly          # logs are moved to raw/nightly/<night>/<name>
  min_age_minutes: 10.0            # modified more recently: still being written, next night
  footer_grace_hours: 24.0         # MCAP without footer older than this: taken in (crashed logger)
  suffixes: [.mcap, .csv]
  history_dir: processed/history   # ledger, nights, trends.csv, dvc logs: not a DVC out
  summary_json: reports/nightly.json
  lock_file: .aircap-nightly.lock
  ingest_dir: processed/ingest     # where dvc.yaml's stages write (read after dvc repro)
  ingest_cache: processed/cache/ingest
  cache_root: processed/cache       # the stages' content-hash caches
  cache_max_age_days: 30.0         # after a good night, cache entries unused this long go (0: never)
  fit_dir: processed/fit
  kinematics_dir: processed/kinematics
  prewarm_workers: 0               # processes reading new logs into the ingest cache first;
                                   # 0: no gain measured on 2 cores (docs/nightly.md)
  dvc_timeout_s: 21600.0           # stop dvc repro after 6 h
  night_rollover_hour: 12          # a job started before noon belongs to the previous night
  baseline_nights: 3               # first nights of a rig's series = its baseline
  p0_tolerance_pa: 1000.0          # |p_r0 gauge| below this counts as p_r0 = 0
  drift_limits_rel:                # alarm when |value - baseline| / |baseline| exceeds
    tau_c_p0_s: 0.15
    knee_gauge_pa: 0.15
    c_re: 0.15
    peak_v_m_s: 0.15
    strokes_to_stall: 0.25

validate:
  # validation and calibration (pipeline/analysis/validate.py, calibrate.py; docs/validation.md).
  # Pressures Pa (gauge where named), speeds m/s, times s, volumes m^3.
  model_set: paper-figures     # model variant of processed/sim, compared "before" calibration
  match_pressure_pa: 2000.0    # supply and p_r0 of a simulated run agree within this
  match_volume_rel: 0.02       # reservoir volumes agree within this fraction
  speed_drop_fraction: 0.05    # the speed "starts to fall": a stroke 5 % slower than the first
  trace_max_points: 2000       # points per run in plots/traces.csv
  workers: 2                   # processes for the per-run simulations and comparisons (1: none)
  tolerances:                  # pass if |sim - exp| <= abs + rel x |exp| (nrmse: <= abs)
    x_nrmse: {abs: 0.05}             # position RMSE / stroke range
    v_nrmse: {abs: 0.10}             # velocity RMSE / velocity range
    p_r_nrmse: {abs: 0.05}           # reservoir pressure RMSE / its range
    peak_v_m_s: {abs: 0.02}          # peak speed per direction
    full_strokes: {abs: 1.0}         # full strokes before the stop
    rise_per_stroke_pa: {abs: 5000.0, rel: 0.05}
    speed_fall_ratio: {abs: 0.10}    # p_r / P_s (gauge) where the speed starts to fall
    tau_c_s: {abs: 0.02, rel: 0.05}
    c_re: {abs: 0.10}
    knee_gauge_pa: {abs: 50000.0}
  paper:                       # tolerances against the paper's (rounded) numbers
    speed_m_s: {abs: 0.02}
    pressure_bar: {abs: 0.3}
    count: {abs: 1.0}
    ratio: {abs: 0.10}
    time_s: {abs: 3.0}               # one stroke at the 6 s period
    volume_m3: {rel: 0.15}           # our effective volume includes the hoses
    parameter: {rel: 1.0e-9}         # Table 1 values: the literal set must equal them
  calibration:
    # lmfit least squares on the experiment's cyclic runs, simulated at a reduced rate
    experiments: [cyclic]
    step_p_r0_gauge_pa: []
    sample_rate_hz: 50.0
    max_nfev: 200                    # bound on function evaluations (keeps dvc repro short)
    tolerance: 1.0e-6                # ftol = xtol (the simulator's own rtol is 1e-5)
    max_duration_s: 18.0             # first 18 s of each run: the strokes up to the stop
    diff_step: 1.0e-3
    jacobian_rel_step: 1.0e-3        # covariance Jacobian step, fraction of the bound range
    x_scale_m: 1.0e-3                # residual scales: position, pressures
    p_scale_pa: 5.0e+3
    channels: [x_m, p_a_pa, p_b_pa, p_r_pa]
    confidence: 0.95
    identifiable_rel_halfwidth: 0.10 # identifiable: interval half-width <= 10 % of the estimate
    high_correlation: 0.95
    ar1_inflation: true              # covariance x (1 + phi) / (1 - phi): residuals correlated in time
    phi_max: 0.999
    static_over_coulomb: 1.5         # breakaway friction follows Coulomb friction
    parameters:                      # bounds; initial = start value (default: model_set's)
      Cf: {min: 0.3, max: 1.0}                       # discharge coefficient (all flow paths)
      exhaust_asymmetry: {min: 0.6, max: 1.4}        # exhaust A / exhaust B effective area
      hose_volume_r_m3: {min: 0.0, max: 3.0e-3}      # effective reservoir = Vr + this
      dead_volume_m3: {min: 2.0e-6, max: 1.5e-4}     # each chamber's dead volume
      coulomb_extend_n: {min: 0.0, max: 150.0, initial: 5.0}
      coulomb_retract_n: {min: 0.0, max: 150.0, initial: 5.0}
      B_kg_s: {min: 0.0, max: 200.0}                 # viscous coefficient
  whatif:                      # calibrated model: C_re for supplies / volumes not measured
    supply_gauge_pa: [3.0e+5, 7.0e+5]
    reservoir_volume_m3: [1.0e-3, 4.0e-3]
    p_r0_step_gauge_pa: 0.5e+5
    t_end_s: 3.0
    sample_rate_hz: 500.0
