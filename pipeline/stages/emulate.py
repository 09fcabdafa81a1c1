"""aircap emulate: write the synthetic experiment logs that ship in raw/.

These are NOT measurements. Each run is the simulator with the `emulated` parameter set
(Stribeck friction with direction asymmetry, valve delay) plus the rig's sensor noise and
1/6000 quantization, labelled source=emulated, written in the three formats of the rig-log spec.
A truncated MCAP (a logger that crashed) and a CSV with an unknown unit are added on purpose, so a
fresh clone shows how ingest recovers and rejects files. Deterministic: the same params.yaml gives
byte-identical files.

    aircap emulate --out raw/emulated
    aircap emulate --out DIR --params lab.yaml --set emulate.rig_id=rig-42 --set emulate.source=rig

Another rig: a parameters file (or --set) with another `emulate` block: its parameter set
(geometry: A_m2 = bore, stroke_m, Vr_m3), rig_id, started_at (fractions of a second kept),
source (`emulated`, or `rig` for a test that plays a measuring lab: the notes still say
SYNTHETIC) and runs (scenario, format, sample rate).
"""
from __future__ import annotations

import argparse
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import ParamsError
from pipeline.formats.atomic import atomic_write_bytes
from pipeline.formats.mcap_block import write_block_mcap
from pipeline.formats.mcap_sample import write_sample_mcap
from pipeline.formats.plc_csv import write_plc_csv
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import add_params_argument, apply_overrides, block, build, load_params
from pipeline.schema import EXPERIMENT_SOURCES, PA_PER_BAR
from pipeline.stages.simulate import start_time

FORMATS = ("mcap-block", "mcap-sample", "plc-csv")


@dataclass(frozen=True)
class EmulatedRun:
    scenario: str
    format: str
    sample_rate_hz: float
    supply_gauge_pa: float | None = None   # pick one supply of a sweep scenario
    damage: str = ""                       # "", "truncate", "unknown-unit"
    parameter_set: str | None = None       # another model set for this run (default: the block's)
    rig_id: str | None = None              # another rig for this run (default: the block's)

    def check(self, where: str) -> None:
        if self.format not in FORMATS:
            raise ParamsError(f"{where}.format = {self.format!r}; expected one of {FORMATS}")
        if self.damage not in ("", "truncate", "unknown-unit"):
            raise ParamsError(f"{where}.damage = {self.damage!r}")
        if self.sample_rate_hz <= 0:
            raise ParamsError(f"{where}.sample_rate_hz must be positive")


@dataclass(frozen=True)
class EmulateParams:
    parameter_set: str
    seed: int
    rig_id: str
    started_at: str
    sensor: SensorParams
    runs: tuple[EmulatedRun, ...]
    source: str = "emulated"     # the files' `source`: emulated, or rig (a lab's test double)

    def check(self, where: str) -> None:
        if self.source not in EXPERIMENT_SOURCES:
            raise ParamsError(f"{where}.source = {self.source!r}; expected one of "
                              f"{EXPERIMENT_SOURCES}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for the logs (e.g. raw/emulated)")
    add_params_argument(p, "emulate, model, simulate")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override any parameter, e.g. emulate.rig_id=rig-42")


def _run_id(rig_id: str, started_at: str, spec) -> str:
    stamp = started_at[:16].replace("-", "").replace(":", "")
    if spec.experiment == "step":
        tag = f"step_ps{spec.supply_gauge_pa / PA_PER_BAR:g}_pr{spec.reservoir_initial_gauge_pa / PA_PER_BAR:g}"
    else:
        tag = f"cyclic_{spec.exhaust}"
    return f"{rig_id}_{stamp}_{tag}"


def emulated_logs(params: dict) -> list[tuple[str, bytes]]:
    """(file name, file bytes) of every emulated log, in a fixed order."""
    cfg = build(EmulateParams, block(params, "emulate"), "emulate")
    files, k = [], 0
    for i, entry in enumerate(cfg.runs):
        model = model_params(params, entry.parameter_set or cfg.parameter_set)
        rig_id = entry.rig_id or cfg.rig_id
        specs = scenario_specs(params, entry.scenario)
        if entry.supply_gauge_pa is not None:
            specs = [s for s in specs if s.supply_gauge_pa == entry.supply_gauge_pa]
            if not specs:
                raise ParamsError(f"emulate.runs[{i}]: scenario {entry.scenario} has no supply "
                                  f"{entry.supply_gauge_pa} Pa")
        for spec in specs:
            rng = np.random.default_rng([cfg.seed, k])
            sim = simulate(model, spec, sample_rate_hz=entry.sample_rate_hz)
            start_ns, started_at = start_time(cfg.started_at, 120.0 * k)
            k += 1
            run_id = _run_id(rig_id, started_at, spec)
            if entry.damage:
                run_id += f"_{entry.damage}"
            meta = {**sim.meta, "rig_id": rig_id, "run_id": run_id, "source": cfg.source,
                    "started_at": started_at, "operator": "aircap emulate",
                    "sample_rate_hz": f"{entry.sample_rate_hz:g}",
                    "notes": f"SYNTHETIC: simulator (parameter set {model.name}) + sensor noise "
                             f"{cfg.sensor.position_noise_m * 1e3:g} mm rms, 1/{cfg.sensor.adc_counts} "
                             f"quantization; not a measurement"}
            meta.pop("model_parameter_set", None)
            meta["emulated_parameter_set"] = model.name
            cols = {"t_ns": sim.log_columns(start_ns)["t_ns"], **measure(sim, cfg.sensor, rng)}
            name, data = _encode(entry, meta, cols)
            files.append((name, data))
    return files


def _encode(entry: EmulatedRun, meta: dict, cols: dict) -> tuple[str, bytes]:
    run_id = meta["run_id"]
    if entry.format == "plc-csv":
        text = io.StringIO()
        write_plc_csv(text, meta, cols, sep=";", decimal=",", time_unit="ms",
                      position_unit="mm", pressure_unit="bar")
        data = text.getvalue()
        if entry.damage == "unknown-unit":
            data = data.replace("[bar]", "[psig]")
        return f"{run_id}.csv", data.encode("utf-8")
    buf = io.BytesIO()
    if entry.format == "mcap-block":
        write_block_mcap(buf, meta, cols, samples_per_block=500, chunk_size=64 * 1024)
    else:
        write_sample_mcap(buf, meta, cols, pressure_reference="gauge", chunk_size=64 * 1024)
    data = buf.getvalue()
    if entry.damage == "truncate":
        data = data[: int(len(data) * 0.6)]  # a logger that crashed: no footer, last chunk cut
    return f"{run_id}.mcap", data


def run(args: argparse.Namespace) -> int:
    params = apply_overrides(load_params(args.params), args.set)
    for name, data in emulated_logs(params):
        atomic_write_bytes(args.out / name, data)
        print(f"{args.out / name}: {len(data) / 1024:.0f} KiB")
    return 0
