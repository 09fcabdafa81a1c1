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
      - pipeline/stages/ingest.py
    params:
      - ingest
    outs:
      - processed/ingest
      - processed/cache/ingest:
          persist: true
          cache: false
  fit:
    cmd: aircap fit processed/ingest --out processed/fit --exit-zero
    deps:
      - processed/ingest
      - pipeline/analysis/stepfit.py
      - pipeline/analysis/knee.py
      - pipeline/stages/fit.py
      - pipeline/formats/parquet.py
      - pipeline/params.py
    params:
      - fit
    outs:
      - processed/fit
