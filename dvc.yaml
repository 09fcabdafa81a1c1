# aircap pipeline. Paths live here and are passed to the stages; parameters live in params.yaml.
# Each stage lists its own code as a dependency and reads only its own params block.
stages:
  simulate:
    cmd: aircap simulate --all --out processed/sim
    deps:
      - pipeline/model
      - pipeline/stages/simulate.py
      - pipeline/formats/mcap_block.py
      - pipeline/formats/rigblock.py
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
      - pipeline/ingest
      - pipeline/formats
      - pipeline/schema.py
      - pipeline/cachedir.py
      - pipeline/stages/ingest.py
    params:
      - ingest
    outs:
      - processed/ingest
      - processed/cache/ingest:
          persist: true
          cache: false
  kinematics:
    cmd: aircap kinematics processed/ingest --out processed/kinematics --cache processed/cache/kinematics --exit-zero
    deps:
      - processed/ingest
      - pipeline/analysis/kinematics.py
      - pipeline/analysis/velocity.py
      - pipeline/analysis/strokes.py
      - pipeline/analysis/stickslip.py
      - pipeline/stages/kinematics.py
      - pipeline/formats/parquet.py
      - pipeline/nightly/runcache.py
      - pipeline/cachedir.py
      - pipeline/params.py
    params:
      - kinematics
    outs:
      - processed/kinematics
      - processed/cache/kinematics:
          persist: true
          cache: false
  fit:
    cmd: aircap fit processed/ingest --out processed/fit --cache processed/cache/fit --exit-zero
    deps:
      - processed/ingest
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/knee.py
      - pipeline/stages/fit.py
      - pipeline/formats/parquet.py
      - pipeline/nightly/runcache.py
      - pipeline/cachedir.py
      - pipeline/params.py
    params:
      - fit
    outs:
      - processed/fit
      - processed/cache/fit:
          persist: true
          cache: false
  validate:
    cmd: >-
      aircap validate processed/ingest --out processed/validation
      --reference reference/paper-reference.yaml --cache processed/cache/validate
    deps:
      - processed/ingest
      - reference/paper-reference.yaml
      - pipeline/analysis/validate.py
      - pipeline/analysis/calibrate.py
      - pipeline/analysis/kinematics.py
      - pipeline/analysis/velocity.py
      - pipeline/analysis/strokes.py
      - pipeline/analysis/stickslip.py
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/knee.py
      - pipeline/model
      - pipeline/stages/validate.py
      - pipeline/stages/fit.py
      - pipeline/memo.py
      - pipeline/nightly/runcache.py
      - pipeline/cachedir.py
      - pipeline/params.py
    params:
      - validate
      - model
      - simulate
      - kinematics
      - fit
    outs:
      - processed/validation/validation.json
      - processed/validation/plots:
          cache: false
      - processed/cache/validate:
          persist: true
          cache: false
    metrics:
      - processed/validation/metrics.json:
          cache: false
  trends:
    cmd: aircap nightly --trends-only --out processed/trends
    deps:
      - processed/ingest
      - processed/fit
      - processed/kinematics
      - pipeline/nightly
      - pipeline/stages/nightly.py
      - pipeline/analysis/knee.py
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
      - pipeline/report
      - pipeline/analysis/airbalance.py   # the air-balance check the report shows
      - pipeline/analysis/knee.py         # hinge() draws the fitted knee in Fig. 1
      - pipeline/analysis/stepfit.py      # fopdt() draws the fit diagnostic
      - pipeline/stages/report.py
      - pipeline/memo.py
      - pipeline/nightly/runcache.py
      - pipeline/cachedir.py
    params:
      - report
    outs:
      - reports/report.html
      - reports/report.pdf
      - processed/cache/report:
          persist: true
          cache: false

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
