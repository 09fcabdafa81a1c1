# aircap pipeline. Paths live here and are passed to the stages; parameters live in params.yaml.
# Each stage lists its own code as a dependency and reads only its own params block.
stages:
  simulate:
    cmd: aircap simulate --all --out processed/sim
    deps:
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/formats/__init__.py
      - pipeline/formats/atomic.py
      - pipeline/formats/mcap_block.py
      - pipeline/formats/rigblock.py
      - pipeline/model
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/simulate.py
    params:
      - model
      - simulate
    outs:
      - processed/sim
  ingest:
    cmd: aircap ingest raw processed/sim --out processed/ingest --cache processed/cache/ingest --exit-zero
    deps:
      - raw
      - processed/sim
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/sampling.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/profiles
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/ingest.py
    params:
      - ingest
    outs:
      - processed/ingest
  kinematics:
    cmd: aircap kinematics processed/ingest --out processed/kinematics --cache processed/cache/kinematics --exit-zero
    deps:
      - processed/ingest
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/kinematics.py
      - pipeline/analysis/lm.py
      - pipeline/analysis/sampling.py
      - pipeline/analysis/stickslip.py
      - pipeline/analysis/stickslip_kernels.py
      - pipeline/analysis/strokes.py
      - pipeline/analysis/strokes_kernels.py
      - pipeline/analysis/velocity.py
      - pipeline/analysis/velocity_kernels.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/executor.py
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/kinematics.py
    params:
      - kinematics
      - ingest.gap_factor
      - parallel
    outs:
      - processed/kinematics
  fit:
    cmd: >-
      aircap fit processed/ingest --out processed/fit --cache processed/cache/fit
      --knee-cache processed/cache/knee --exit-zero
    deps:
      - processed/ingest
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/fitparams.py
      - pipeline/analysis/sampling.py
      - pipeline/analysis/knee.py
      - pipeline/analysis/knee_methods.py
      - pipeline/analysis/knee_params.py
      - pipeline/analysis/knee_threshold.py
      - pipeline/analysis/quantiles.py
      - pipeline/analysis/kneecurve.py
      - pipeline/model/__init__.py
      - pipeline/model/compiled.py  # physics.OrificeFlow.flow runs the kernel
      - pipeline/model/rk_kernel.py  # loaded by compiled.py by path
      - pipeline/model/physics.py   # eq. 2 (C_r) of the knee table
      - pipeline/analysis/lm.py
      - pipeline/analysis/rounding.py
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/stepmeasure.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/executor.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/fit.py
    params:
      - fit
      - parallel
    outs:
      - processed/fit
  validate:
    cmd: >-
      aircap validate processed/ingest --out processed/validation
      --reference reference/paper-reference.yaml --cache processed/cache/validate
      --knee-cache processed/cache/knee --exit-zero
    deps:
      - processed/ingest
      - reference/paper-reference.yaml
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/fitparams.py
      - pipeline/analysis/sampling.py
      - pipeline/analysis/validate
      - pipeline/analysis/agreement.py
      - pipeline/schema.py
      - pipeline/analysis/calibrate.py
      - pipeline/analysis/lm.py
      - pipeline/analysis/kinematics.py
      - pipeline/analysis/knee.py
      - pipeline/analysis/knee_methods.py
      - pipeline/analysis/knee_params.py
      - pipeline/analysis/knee_threshold.py
      - pipeline/analysis/quantiles.py
      - pipeline/analysis/kneecurve.py
      - pipeline/analysis/rounding.py
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/stepmeasure.py
      - pipeline/analysis/stickslip.py
      - pipeline/analysis/stickslip_kernels.py
      - pipeline/analysis/strokes.py
      - pipeline/analysis/strokes_kernels.py
      - pipeline/analysis/velocity.py
      - pipeline/analysis/velocity_kernels.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/model
      - pipeline/executor.py
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/fit.py
      - pipeline/stages/validate.py
    params:
      - validate
      - model
      - simulate
      - kinematics
      - fit
      - parallel
    outs:
      - processed/validation/validation.json
      - processed/validation/plots:
          cache: false
    metrics:
      - processed/validation/metrics.json:
          cache: false
  trends:
    cmd: aircap nightly --trends-only --out processed/trends --knee-cache processed/cache/knee
    deps:
      - processed/ingest
      - processed/fit
      - processed/kinematics
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/sampling.py
      - pipeline/analysis/knee.py
      - pipeline/analysis/knee_methods.py
      - pipeline/analysis/knee_params.py
      - pipeline/analysis/knee_threshold.py
      - pipeline/analysis/quantiles.py
      - pipeline/analysis/kneecurve.py
      - pipeline/model/__init__.py
      - pipeline/model/compiled.py  # physics.OrificeFlow.flow runs the kernel
      - pipeline/model/rk_kernel.py  # loaded by compiled.py by path
      - pipeline/model/physics.py   # eq. 2 (C_r) of the knee table
      - pipeline/analysis/lm.py
      - pipeline/analysis/rounding.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/executor.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/nightly/__init__.py
      - pipeline/nightly/context.py
      - pipeline/nightly/dvcrun.py
      - pipeline/nightly/guard.py
      - pipeline/nightly/housekeeping.py
      - pipeline/nightly/intake.py
      - pipeline/nightly/job.py
      - pipeline/nightly/lock.py
      - pipeline/nightly/outcome.py
      - pipeline/nightly/params.py
      - pipeline/nightly/progress.py
      - pipeline/nightly/results.py
      - pipeline/nightly/summary.py
      - pipeline/nightly/trends.py
      - pipeline/nightly/warmup.py
      - pipeline/params.py
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/nightly.py
    params:
      - nightly
      - fit.knee
      - fit.kappa
    outs:
      - processed/trends
  report:
    cmd: >-
      aircap report --ingest processed/ingest --kinematics processed/kinematics
      --fit processed/fit --validation processed/validation --trends processed/trends
      --reference reference/paper-reference.yaml
      --html reports/report.html --pdf reports/report.pdf --exit-zero
      --cache processed/cache/report
    deps:
      - processed/ingest
      - processed/kinematics
      - processed/fit
      - processed/validation
      - processed/trends
      - reference/paper-reference.yaml
      - params.yaml            # the report shows its hash and the values that differ from defaults
      - pipeline/__init__.py
      - pipeline/analysis/__init__.py
      - pipeline/analysis/fitparams.py
      - pipeline/analysis/sampling.py
      - pipeline/analysis/airbalance.py   # the air-balance check the report shows
      - pipeline/analysis/agreement.py    # page 1's verdicts: the paper table's rule
      - pipeline/analysis/kinematics.py
      - pipeline/analysis/knee.py
      - pipeline/analysis/knee_methods.py
      - pipeline/analysis/knee_params.py
      - pipeline/analysis/knee_threshold.py
      - pipeline/analysis/quantiles.py
      - pipeline/analysis/kneecurve.py
      - pipeline/model/__init__.py
      - pipeline/model/compiled.py  # physics.OrificeFlow.flow runs the kernel
      - pipeline/model/rk_kernel.py  # loaded by compiled.py by path
      - pipeline/model/physics.py   # eq. 2 (C_r) of the knee table
      - pipeline/analysis/lm.py
      - pipeline/analysis/rounding.py
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/stepmeasure.py
      - pipeline/analysis/stickslip.py
      - pipeline/analysis/stickslip_kernels.py
      - pipeline/analysis/strokes.py
      - pipeline/analysis/strokes_kernels.py
      - pipeline/analysis/velocity.py
      - pipeline/analysis/velocity_kernels.py
      - pipeline/cache
      - pipeline/errors.py
      - pipeline/memtune.py
      - pipeline/executor.py
      - pipeline/formats
      - pipeline/ingest
      - pipeline/params.py
      - pipeline/report
      - pipeline/schema.py
      - pipeline/stages/__init__.py
      - pipeline/stages/fit.py
      - pipeline/stages/report.py
    params:
      - report
    outs:
      - reports/report.html
      - reports/report.pdf

plots:
  - tau_c_vs_p_r0:
      title: "tau_c vs p_r0 per supply: experiment (source emulated = SYNTHETIC), simulation, calibrated"
      template: linear
      x: p_r0_gauge_bar
      y:
        processed/validation/plots/tau_c_by_series.csv: [experiment_4bar, simulation_4bar, calibrated_4bar, experiment_5bar, simulation_5bar, calibrated_5bar, experiment_6bar, simulation_6bar, calibrated_6bar]
      x_label: "p_r0 (bar gauge)"
      y_label: "tau_c (s)"
  - position_cyclic_reservoir:
      title: "position (m), cyclic run with reservoir: experiment (SYNTHETIC if emulated) vs simulation vs calibrated"
      template: linear
      x: t_s
      y:
        processed/validation/plots/traces_reservoir.csv: [x_exp_m, x_sim_m, x_cal_m]
  - reservoir_pressure_cyclic:
      title: "reservoir pressure (bar gauge), cyclic run: experiment (SYNTHETIC if emulated) vs simulation vs calibrated"
      template: linear
      x: t_s
      y:
        processed/validation/plots/traces_reservoir.csv: [p_r_exp_bar, p_r_sim_bar, p_r_cal_bar]
  - position_cyclic_atmosphere:
      title: "position (m), cyclic run to atmosphere: experiment (SYNTHETIC if emulated) vs simulation vs calibrated"
      template: linear
      x: t_s
      y:
        processed/validation/plots/traces_atmosphere.csv: [x_exp_m, x_sim_m, x_cal_m]
  - verdicts_in_out_of_sample:
      title: "verdict counts: out of sample (validation) vs in sample (fit quality), leave one supply out, paper claims (SYNTHETIC data if emulated)"
      template: bar_horizontal
      x: fail
      y:
        processed/validation/plots/verdicts.csv: comparison
  - leave_one_supply_out_tau_c:
      title: "leave one supply out: tau_c of the held-out supply, experiment vs predicted (calibrated on the other supplies)"
      template: linear
      x: p_r0_gauge_bar
      y:
        processed/validation/plots/loso_tau_c.csv: [experiment_emu-01_4bar, predicted_emu-01_4bar, experiment_emu-01_5bar, predicted_emu-01_5bar, experiment_emu-01_6bar, predicted_emu-01_6bar]
      x_label: "p_r0 (bar gauge)"
      y_label: "tau_c (s)"
  - decision_stop_pressure:
      title: "where to stop capturing (bar gauge) per rig and supply (interval: stop_lo/hi_gauge_bar in decision.csv)"
      template: bar_horizontal
      x: stop_gauge_bar
      y:
        processed/validation/plots/decision.csv: rig_supply
  - whatif_c_re_volume:
      title: "what-if: C_re of the calibrated model against the effective reservoir volume (intervals in whatif_c_re_long.csv)"
      template: linear
      x: reservoir_volume_l
      y:
        processed/validation/plots/whatif_c_re.csv: [c_re_emu-01_4bar, c_re_emu-01_5bar, c_re_emu-01_6bar, c_re_emu-02_5bar]
      x_label: "effective reservoir volume (L)"
      y_label: "C_re"
