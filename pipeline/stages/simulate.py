"""aircap simulate: the paper's model as a virtual rig.

Writes one MCAP file per run (block layout, source=sim) into --out. The parameter set comes from
params.yaml (model.parameter_set) unless --parameter-set names another; --model-param KEY=VALUE
overrides single values of that set (e.g. --model-param B_kg_s=25); --solver picks the integrator
(docs/model.md: dopri5, compiled with numba, the default; dopri5-python, its reference; lsoda).
"""
from __future__ import annotations

import argparse
import io
from datetime import datetime, timedelta, timezone
from pathlib import Path

from pipeline.errors import ParamsError
from pipeline.formats.atomic import atomic_write_bytes
from pipeline.formats.mcap_block import write_block_mcap
from pipeline.model.params import SOLVERS, model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import add_params_argument, apply_overrides, block, load_params, load_yaml
from pipeline.schema import check_run_id


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenario of params.yaml simulate.scenarios (repeatable)")
    p.add_argument("--all", action="store_true", help="simulate every scenario")
    p.add_argument("--list", action="store_true", help="list scenarios and parameter sets")
    p.add_argument("--out", type=Path, help="folder for the MCAP files")
    add_params_argument(p, "model, simulate")
    p.add_argument("--parameter-set", metavar="NAME", help="model parameter set (model.sets)")
    p.add_argument("--model-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override one value of the chosen parameter set")
    p.add_argument("--solver", choices=SOLVERS,
                   help="integrator (default: the parameter set's `solver`, dopri5): dopri5 is the "
                        "numba-compiled one, dopri5-python the same code uncompiled, lsoda "
                        "scipy's (its last bits follow the BLAS kernel)")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override any params.yaml value (dotted path)")


def parse_model_overrides(items: list[str]) -> dict[str, object]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ParamsError(f"--model-param {item!r} is not KEY=VALUE")
        key, value = item.split("=", 1)
        out[key.strip()] = load_yaml(value)
    return out


def start_time(text: str, offset_s: float) -> tuple[int, str]:
    """(ns since the epoch, ISO 8601) of `text` + offset."""
    try:
        t0 = datetime.fromisoformat(text)
    except ValueError:
        raise ParamsError(f"started_at {text!r} is not ISO 8601") from None
    if t0.tzinfo is None:
        raise ParamsError(f"started_at {text!r} has no UTC offset")
    t = t0 + timedelta(seconds=offset_s)
    # integer arithmetic: a start between whole seconds keeps its microseconds exactly
    d = t - datetime(1970, 1, 1, tzinfo=timezone.utc)
    ns = ((d.days * 86_400 + d.seconds) * 1_000_000 + d.microseconds) * 1_000
    return ns, t.isoformat()


def run(args: argparse.Namespace) -> int:
    params = apply_overrides(load_params(args.params), args.set)
    sim_block = block(params, "simulate")
    scenarios = block(sim_block, "scenarios")
    if args.list:
        print("scenarios:")
        for name, entry in scenarios.items():
            n = len(scenario_specs(params, name))
            print(f"  {name:20s} {entry.get('experiment')}, exhaust {entry.get('exhaust')}, {n} run(s)")
        print("parameter sets (model.sets):")
        default = block(params, "model").get("parameter_set")
        for name in block(block(params, "model"), "sets"):
            print(f"  {name}{'  (default)' if name == default else ''}")
        return 0
    names = list(scenarios) if args.all else (args.scenario or [])
    if not names:
        raise ParamsError("name a --scenario (or --all, or --list to see them)")
    if args.out is None:
        raise ParamsError("--out DIR is required")
    model = model_params(params, args.parameter_set)
    if args.model_param:
        model = model.replace(**parse_model_overrides(args.model_param))
    if args.solver:
        model = model.replace(solver=args.solver)
    per_block = int(sim_block.get("samples_per_block", 1000))
    k = 0
    for name in names:
        for spec in scenario_specs(params, name):
            check_run_id(spec.run_id)
            sim = simulate(model, spec)
            start_ns, started_at = start_time(str(sim_block.get("started_at")), 60.0 * k)
            meta = {**sim.meta, "started_at": started_at,
                    "notes": f"simulated: aircap simulate, parameter set {model.name}"}
            buf = io.BytesIO()
            write_block_mcap(buf, meta, sim.log_columns(start_ns), samples_per_block=per_block)
            atomic_write_bytes(args.out / f"{spec.run_id}.mcap", buf.getvalue())
            print(f"{args.out / (spec.run_id + '.mcap')}: {sim.t_s.size} samples, "
                  f"mass balance {sim.mass_balance_error():.1e}")
            k += 1
    return 0
