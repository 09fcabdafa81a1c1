model:
  # The paper's model (pipeline/model). Every parameter, its default and its reason: docs/model.md.
  # Pressures in Pa; supply pressures are read as gauge (supply_reference). Sets inherit from `base`.
  parameter_set: paper-figures     # the set `aircap simulate` uses unless told otherwise
  # Each set may name its `solver`: dopri5 (the default: compiled with numba, the same bytes on
  # every x86-64 machine), dopri5-python (its uncompiled reference) or lsoda (scipy's; its last
  # bits follow the BLAS kernel); docs/model.md.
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
    emulated-structural:           # a rig the model family does not contain (docs/model.md): tests only
      base: emulated
      energy_balance: true         # chamber and reservoir temperatures as states, not isothermal
      chamber_heat_w_k: 0.5        # ~0.02 m2 of cylinder wall x ~25 W/(m2 K) forced convection
      reservoir_heat_w_k: 1.0      # 2 L steel tank, ~0.09 m2 x ~10 W/(m2 K)
      check_valve_cracking_pa: 2.0e+4   # non-return valves that open at 0.2 bar
      rod_diameter_m: 0.012        # single rod on chamber B's side: annulus 6.9e-4 m2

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
  # one step run (pipeline/analysis/stepfit.py, stepmeasure.py; docs/fits.md); times s, m
  step:
    pre_step_s: 0.05         # samples this long before the step enter the model fit (pin x0)
    rest_s: 0.2              # rest before the step whose median is x0 (20 samples at 100 Hz)
    reach_fraction: 0.9      # travel / stroke below which a run did not reach the end stop
    settle_s: 0.1            # the last settle_s must move slower than settle_speed_m_s
    settle_speed_m_s: 0.01   #   (least-squares slope: 0.2 mm noise alone gives ~1 mm/s)
    crossing_window_fraction: 0.15  # local fit spans +-15 % of the travel around a crossing
    crossing_degree: 3       # cubic: coverage 0.95 / 0.94 at 1 kHz / 100 Hz (quadratic 0.91)
    crossing_min_samples: 8  # at least this many samples in a crossing window
    bootstrap_draws: 200     # residual-bootstrap draws per run (interval of tau_c)
    bootstrap_seed: 20261216 # with the run's sample count: reproducible intervals
    confidence: 0.95
    model_tail_s: 0.1        # model window ends this long after arrival at the end stop
    model_max_samples: 600   # the model is fitted on at most this many samples (thinned): 2x
                             #   faster at 1 kHz, its tau_c moves < 0.1 ms
    model_misfit_ratio_max: 2.0    # flag model_misfit: model rms above 2x the sensor noise
    model_t63_tolerance_rel: 0.05  # flag model_t63_disagrees: model tau_c vs measured > 5 %
    step_phase: on_sample    # valve edge at the first sample reading 1 (the logger records its
                             #   own command: simulator, shipped emulated logs); "unknown" for
                             #   a command not locked to the sampling clock (+-dt/2; a run's
                             #   metadata step_phase overrides it; docs/fits.md)
  # knee of tau_c(p_r0) per supply pressure (pipeline/analysis/knee.py)
  knee:
    # C_re's knee: the p_r0 where tau_c first exceeds its flat-region level by rise_fraction
    # (docs/fits.md: chosen by measurement; the hinge and Kneedle are cross-checks)
    flat_fraction_of_supply: 0.3   # levels p_r0 <= 0.3 P_s form the flat region (paper: flat
                                   #   to about P_s / 2; 0.3 keeps two levels clear of the knee)
    rise_fraction: 0.05      # 5 % above the flat level: 10x the tau_c noise of a run, and the
                             #   emulated 5 bar curve is still within 1 % at 2 bar
    interval_draws: 400      # Monte Carlo draws of the level values for the knee interval
    min_points: 5            # distinct p_r0 levels a curve needs
    grid_step_pa: 1000.0     # profile resolution over the knee location
    confidence: 0.95
    test_alpha: 0.05         # knee-existence (sup-F) test level
    null_draws: 999          # Monte Carlo draws of the test's null
    seed: 20261213
    # C_re(s) at these acceptable slowdowns s (knee_slowdown.csv); rise_fraction above is the
    # primary s, the C_re of knee.csv and of the report (issue 25, docs/fits.md)
    slowdowns: [0.02, 0.05, 0.10, 0.20]
    max_interp_c_re: 0.01    # interpolation part of the C_re interval above +-0.01 (C_re is
                             #   printed to two decimals): design too coarse, levels to add named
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
  # Bounds on MCAP decompression (a zstd bomb must not take the memory; docs/ingest.md). A chunk
  # over a bound is skipped as damage, the rest of the file is read.
  mcap_max_chunk_bytes: 67108864     # 64 MiB declared uncompressed per chunk: writers close chunks
                                     # at about 1 MiB (mcap's Python writer, ours); 64x headroom
  mcap_max_decompressed_ratio: 50.0  # all chunks together at most 50x the file's size: rig logs
                                     # decompress to 3-5x, a constant (degenerate) run to 17x
  max_run_id_chars: 128        # runs/<run_id>.parquet + temporary names fit 255-byte file names
  max_duration_s: 86400.0      # a run spanning more than a day has a wrong timestamp (2^63-1 ns)
  min_supply_gauge_pa: 5.0e+4  # metadata supply below 0.5 bar: nothing moves (wrong unit?)
  max_supply_gauge_pa: 1.2e+6  # above 12 bar: beyond the rated pressure of rig components
  metadata_pressure_tolerance_pa: 2.0e+4   # metadata p_s / p_r0 vs measured before the step:
  metadata_pressure_tolerance_rel: 0.1     #   sensor accuracy ~1 % of 10 bar + regulator set

emulate:
  # `aircap emulate --out raw/emulated` wrote the synthetic experiment logs in raw/ (SYNTHETIC:
  # simulator with friction + sensor noise, source=emulated). Changing this block changes what
  # the command writes, not raw/ itself: raw/ is input and only a person replaces it.
  parameter_set: emulated
  seed: 20261212
  rig_id: emu-01
  source: emulated                    # the files' source: emulated, or rig (a lab's test double)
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
  cutoff_effect_hz: [6.0, 8.0, 10.0, 12.0, 15.0]   # cyclic capture runs' events counted again at
                           # these velocity cut-offs (processed/kinematics/cutoff_effect.csv)
  velocity:
    cutoff_hz: 8.0           # -3 dB of one Butterworth pass, -6 dB forward-backward (zero-phase)
    filter_order: 2          # order of one pass (forward + backward doubles it)
    break_window_s: 0.04     # line fits either side of a candidate velocity break
    break_jump_m_s: 0.12     # slope change that makes a break (end-stop impacts, sticks)
    edge_fit_s: 0.05         # line fitted at each piece end to pad it
    break_end_zone_fraction: 0.03  # a break is cut only within this x the travel of its ends
                             # (impacts, starts); mid-travel the velocity is continuous
    jitter_fraction: 0.25    # a step off the median by more than this (not a gap): irregular,
                             # flagged; uneven segments are resampled onto an even grid
                             # (gaps: ingest.gap_factor, the one rule for ingest and kinematics)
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
    max_offset_fraction: 0.1 # retracted end > this x stroke_m from the log's zero: implausible
                             # (reported in runs.csv position_note); positions are always
                             # measured from the retracted end (the run's lowest position)
  stick_slip:
    threshold_m_s: 0.07      # paper: "stick-slip motion, when the piston velocity is less than 0.07 m/s"
    hysteresis_m_s: 0.02     # slow until |v| > threshold + hysteresis
    min_duration_s: 0.02     # shortest event
    band: [0.05, 0.95]       # judged only between 5 % and 95 % of the stroke
    reference_speed_m_s: 0.34  # the paper's rig's stroke speed, for which threshold_m_s is set;
                             # a slow rig (full strokes' median peak speed below threshold +
                             # hysteresis) gets threshold x its speed / this (and hysteresis,
                             # still speed alike), at least noise_factor x its noise floor
    noise_factor: 5.0        # (runs.csv: threshold_m_s, threshold_basis, stroke_speed_m_s)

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
  pdf_figure_dpi: 200            # the PDF's figures: PNG at this resolution (HTML: the same figure as SVG)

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

parallel:
  # where the stages' independent per-run work runs (kinematics, fit, validate pairs):
  # pipeline/executor.py, docs/nightly.md "On a cluster". It never changes a result (the outputs
  # are byte-identical whichever runs them, tested), only the wall time.
  scheduler: processes         # processes: a pool of `workers` processes here (1: in-process);
                               # local-cluster: a dask LocalCluster of `workers` processes;
                               # tcp://HOST:8786: a dask scheduler (--scheduler overrides)
  workers: 2                   # local processes: this machine has 2 cores
  retries: 2                   # dask: a task that raises runs again this often (analysis
                               # errors are caught in the task and come back as that run's
                               # error; left: e.g. a read error on a shared file system)
  allowed_failures: 3          # local-cluster: a task whose worker dies moves on this often,
                               # then its stage fails (dask's default; a remote scheduler uses
                               # its own distributed.scheduler.allowed-failures)
  connect_timeout_s: 30.0      # dask: the scheduler and one worker must answer within this

validate:
  # validation and calibration (pipeline/analysis/validate.py, calibrate.py; docs/validation.md).
  # Pressures Pa (gauge where named), speeds m/s, times s, volumes m^3.
  model_set: paper-figures     # model variant of processed/sim, compared "before" calibration
  match_pressure_pa: 2000.0    # supply and p_r0 of a simulated run agree within this
  match_volume_rel: 0.02       # reservoir volumes agree within this fraction
  speed_drop_fraction: 0.05    # the speed "starts to fall": a stroke 5 % slower than the first
  trace_max_points: 2000       # points per run in plots/traces.csv
  compare_max_duration_s: 120.0  # a long cyclic run repeats its cycles: compare (and simulate
                               # on demand) its first 120 s = 20 cycles at 6 s, which hold the
                               # capture, the stop and steady cycling (docs/validation.md)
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
  paper:                       # one tolerance per numeric claim of reference/paper-reference.yaml
    # Rule (docs/validation.md): half a unit of the last digit the paper quotes; where our
    # measurement is quantized coarser (whole strokes, a stroke start every 3 s), half that
    # quantum. Yes/no claims are exact; inputs, definitions and duplicates are not judged.
    simulation.reservoir.strokes_before_stop: {abs: 0.5, reason: "a count of strokes: exact (half a stroke rounds)"}
    simulation.reservoir.stop_time_s: {abs: 1.5, reason: "the stop is read at a stroke start, every 3 s: half a stroke"}
    simulation.reservoir.peak_speed_m_s: {abs: 0.05, reason: "'about 0.4 m/s': one digit quoted"}
    simulation.reservoir.constant_speed_until_s: {abs: 1.5, reason: "read at a stroke start, every 3 s: half a stroke"}
    simulation.reservoir.tank_pressure_at_constant_speed_end_bar: {abs: 0.05, reason: "'2.6 bar': one decimal quoted"}
    simulation.reservoir.stop_cause: {abs: 0.05, reason: "'equalizes' read as final p_r / P_s = 1; 0.05: the second digit of a ratio of two quoted one-decimal pressures"}
    experiment.atmosphere.peak_speed_m_s.one_direction: {abs: 0.005, reason: "'about 0.34 m/s': two decimals quoted"}
    experiment.atmosphere.peak_speed_m_s.other_direction: {abs: 0.05, reason: "'about 0.3 m/s': one decimal quoted"}
    experiment.reservoir.tank_rise_per_stroke_bar: {abs: 0.05, reason: "'approximately 0.5 bar': one decimal quoted"}
    experiment.reservoir.strokes_before_stop: {abs: 0.0, reason: "'7 to 8 displacements': a range of whole strokes"}
    experiment.reservoir.residual_oscillation_cycles: {abs: 0.5, reason: "'two next cycles': whole cycles; half a cycle is one stroke"}
    experiment.reservoir.peak_speed_m_s.low: {abs: 0.005, reason: "0.30 m/s: two decimals quoted"}
    experiment.reservoir.peak_speed_m_s.high: {abs: 0.005, reason: "0.34 m/s: two decimals quoted"}
    experiment.reservoir.speed_independent_until_ratio: {abs: 0.005, reason: "'approximately 0.50': two decimals quoted"}
    experiment.step.c_re: {abs: 0.005, reason: "'C_re = 0.50': two decimals quoted; our knee interval is added"}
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
    interval_method: auto            # block_bootstrap with >= bootstrap_min_blocks strokes per run
                                     # and direction, else sandwich (HC0 covariance): 2 strokes
                                     # per direction undercover (bench_calibration_coverage.py)
    bootstrap_min_blocks: 10         # strokes per run and direction; fewer: the bootstrap
                                     # undercovers (82-88 % at 2-3 even for white noise), from 10
                                     # it covers (bench_calibration_coverage.py --linear-analog)
    bootstrap_draws: 1000            # replicates / normal draws; the draws propagated to C_re
    bootstrap_seed: 20261216
    static_over_coulomb: 1.5         # breakaway friction follows Coulomb friction
    parameters:                      # bounds; initial = start value (default: model_set's)
      Cf: {min: 0.3, max: 1.0}                       # discharge coefficient (all flow paths)
      exhaust_asymmetry: {min: 0.6, max: 1.4}        # exhaust A / exhaust B effective area
      hose_volume_r_m3: {min: 0.0, max: 3.0e-3}      # effective reservoir = Vr + this
      dead_volume_m3: {min: 2.0e-6, max: 1.5e-4}     # each chamber's dead volume
      coulomb_extend_n: {min: 0.0, max: 150.0, initial: 5.0}
      coulomb_retract_n: {min: 0.0, max: 150.0, initial: 5.0}
      B_kg_s: {min: 0.0, max: 200.0}                 # viscous coefficient
  loso:                        # leave one supply out: calibrate on the step runs of the other
    # supplies (a few p_r0 levels each: the fit costs ~5 ms per run and evaluation), starting
    # from model_set, then predict the held-out supply's tau_c curve and C_re
    experiments: []
    step_p_r0_gauge_pa: [0.0, 1.0e+5, 2.0e+5, 3.0e+5]   # levels below and around the knee
    sample_rate_hz: 100.0            # step responses last ~0.5 s: 100 Hz keeps the rise
    max_nfev: 60                     # a few knobs: converges in well under this
    tolerance: 1.0e-6
    max_duration_s: 0.0
    diff_step: 1.0e-3
    jacobian_rel_step: 1.0e-3
    x_scale_m: 1.0e-3
    p_scale_pa: 5.0e+3
    channels: [x_m, p_a_pa, p_b_pa, p_r_pa]
    confidence: 0.95
    identifiable_rel_halfwidth: 0.10
    high_correlation: 0.95
    ar1_inflation: true
    phi_max: 0.999
    interval_method: block_bootstrap
    bootstrap_draws: 1000
    bootstrap_seed: 20261216
    static_over_coulomb: 1.5         # as the main calibration
    parameters:                      # what sets the speed of an extending stroke
      Cf: {min: 0.3, max: 1.0}
      dead_volume_m3: {min: 2.0e-6, max: 1.5e-4}
      hose_volume_r_m3: {min: 0.0, max: 3.0e-3}
      coulomb_extend_n: {min: 0.0, max: 150.0, initial: 5.0}
  decision:                    # where to stop capturing, per rig and supply (calibrated model)
    sample_rate_hz: 200.0            # grid of the cyclic simulations (strokes last ~1 s)
    peak_speed_tolerance: 0.05       # a run stopped there: every stroke within 5 % of the first
    mass_balance_tolerance: 1.0e-6   # the simulator keeps the balance to round-off (docs/model.md)
    whatif_volumes_m3: [1.0e-3, 2.0e-3, 3.0e-3, 4.0e-3]   # effective reservoir volumes, 1-4 L
    whatif_supply_area_factors: [0.5, 2.0]               # x the calibrated supply path area
    p_r0_step_gauge_pa: 0.5e+5       # what-if step sweeps: p_r0 = 0, 0.5, ... bar below P_s
    t_end_s: 3.0
    step_sample_rate_hz: 500.0
    c_re_draws: 200                  # calibration draws propagated to each C_re (predicted, what-if)
    c_re_rel_step: 1.0e-2            # tau_c linearized in the knobs: step / bound range
    predict_max_misfit_over_noise: 3.0  # predicted C_re withheld (with the reason) when a run
                                     #   channel's residual rms is above 3x its sample-to-sample
                                     #   noise (out of the family: 3-19 in trials, inside 1.0-2.0),
    predict_max_rms_scaled: 3.0      #   the residual rms above 3 in the calibration's scales
    predict_max_phi: 0.95            #   (1 mm / 5 kPa), residual lag-1 correlation above 0.95,
    predict_min_identifiable: 1      #   or no knob is identifiable,
    predict_omitted_alpha: 0.01      #   or the residuals carry a change no knob expresses (valve
                                     #   delay, breakaway ratio, dead-volume split): score test,
                                     #   family-wise level 0.01 (docs/validation.md)
    whatif_jacobian: shared          # one linearization per rig and supply serves the what-if
                                     # grid (per_point: 7x the sweeps; docs/validation.md)
