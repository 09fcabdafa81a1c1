"""Same bytes under another BLAS kernel (issue 23, item 1): run by hand, not by the tests.

    .venv/bin/python bench/check_blas.py [--keep DIR]

Runs, each in a child process, (1) the simulation (`aircap simulate --scenario
cyclic-reservoir`, 36 s at 1 kHz, the MCAP file), (2) one step fit (the shipped step run at
5 bar, p_r0 = 2 bar: stepfit.fit_step_run, every float at full precision), its first-order
model (the FOPDT fit's parameters, its own tau_c and rms at full precision: model_fit.json), (3) the kinematics
velocity of one run (the shipped cyclic-reservoir run: segmented_velocity's x_hat and v at
full precision, as the velocity Parquet keeps them, with the noise floor: velocity.json) and
(4) the shipped calibration (validate.calibration on raw/emulated's two cyclic runs, first
18 s: knobs, nfev, intervals at full precision), under these environments:

- as it is (whatever OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE the calling shell has);
- OPENBLAS_CORETYPE=Prescott: OpenBLAS's generic x86-64 kernel (set in that child only);
- NPY_DISABLE_CPU_FEATURES=X86_V3: numpy's loops without their AVX2/FMA3 dispatch (SIMD).

and compares the bytes of every output with the first environment's: prints "identical" or
which files differ (with a text file's first differing line). Two forms of the fit results:
*_full.json every float's repr (the last bits, for information: LAPACK / curve_fit inside them
follow the BLAS kernel) and *_written.json at the precision the pipeline writes
(pipeline/formats/precision.py). Exit 0 when the simulation, the model fit, the velocity
and every written form are identical, 1 otherwise. Nothing here sets those variables in the project's
code, tests or CI: only in the children's environment.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "as-is": {},
    "OPENBLAS_CORETYPE=Prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "NPY_DISABLE_CPU_FEATURES=X86_V3": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
}
STEP_RUN = "raw/emulated/emu-01_20261212T0330_step_ps5_pr2.csv"
MODEL_KEYS = ("model_theta_s", "model_tau_s", "model_v_m_s", "model_decel_m_s2", "model_tau_c_s",
              "model_rms_m")
CYCLIC_RUNS = ("raw/emulated/emu-01_20261212T0300_cyclic_atmosphere.mcap",
               "raw/emulated/emu-01_20261212T0302_cyclic_reservoir.mcap")


def full(value):
    """Floats as repr (every bit), recursively; numpy arrays and scalars as lists / floats."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        return {str(k): full(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [full(v) for v in value]
    return value


def child(out: Path) -> None:
    sys.path.insert(0, str(ROOT))
    from pipeline.analysis.calibrate import CalibrationParams, calibrate, calibration_run
    from pipeline.analysis.stepfit import fit_step_run
    from pipeline.analysis.velocity import VelocityParams, segmented_velocity
    from pipeline.analysis.validate.matching import model_for_run, spec_for_run
    from pipeline.cli import main
    from pipeline.formats.precision import round_json
    from pipeline.ingest.api import ingest_file
    from pipeline.ingest.params import IngestParams
    from pipeline.model.params import model_params
    from pipeline.params import build, load_params
    from pipeline.stages.fit import fit_params

    params = load_params(ROOT / "params.yaml")
    assert main(["simulate", "--scenario", "cyclic-reservoir", "--params",
                 str(ROOT / "params.yaml"), "--out", str(out / "sim")]) == 0
    ip = build(IngestParams, dict(params.get("ingest", {})), "ingest")
    _, meta, samples = ingest_file(ROOT / STEP_RUN, ip)
    step = fit_step_run(meta, samples, fit_params(params).step)
    (out / "stepfit_full.json").write_text(json.dumps(full(step), indent=1, sort_keys=True))
    (out / "stepfit_written.json").write_text(json.dumps(round_json(step), indent=1,
                                                         sort_keys=True, allow_nan=True))
    # the model's own numbers (model_misfit_ratio, model_t63_rel_diff and model_window_s also
    # hold tau_c's local fit, LAPACK inside: they are in stepfit_*.json)
    model = {k: step[k] for k in MODEL_KEYS}
    (out / "model_fit.json").write_text(json.dumps(full(model), indent=1, sort_keys=True))
    _, meta, samples = ingest_file(ROOT / CYCLIC_RUNS[1], ip)
    vp = build(VelocityParams, dict(params["kinematics"]["velocity"]), "kinematics.velocity")
    vel = segmented_velocity(samples.t_s.to_numpy(), samples.x_m.to_numpy(), vp)
    (out / "velocity.json").write_text(json.dumps(full({
        "x_hat_m": vel.x_hat_m, "v_m_s": vel.v_m_s, "noise_floor_m_s": vel.noise_floor_m_s,
        "x_noise_m": vel.x_noise_m, "still_s": vel.still_s})))
    cp = build(CalibrationParams, dict(params["validate"]["calibration"]), "validate.calibration")
    runs = []
    for f in CYCLIC_RUNS:
        _, meta, samples = ingest_file(ROOT / f, ip)
        s = samples[samples.t_s <= cp.max_duration_s]
        runs.append(calibration_run(meta, s, spec_for_run(meta, s), cp.sample_rate_hz,
                                    cp.max_duration_s))
    start = model_for_run(model_params(params, params["validate"].get("model_set",
                                                                      "paper-figures")), meta)
    res = calibrate(start, runs, cp)
    summary = res.summary()
    summary.pop("seconds", None)
    summary["draws_head"] = res.draws[:5] if res.draws is not None else None
    (out / "calibration_full.json").write_text(json.dumps(full(summary), indent=1))
    written = {k: v for k, v in summary.items() if k != "draws_head"}
    (out / "calibration_written.json").write_text(
        json.dumps(round_json(written), indent=1, allow_nan=True))
    print(f"nfev {res.nfev} success {res.success}: {res.message}; knobs "
          + ", ".join(f"{e['name']} {e['value']!r}" for e in res.estimates), flush=True)


def files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def first_difference(a: bytes, b: bytes) -> str:
    for i, (la, lb) in enumerate(zip(a.splitlines(), b.splitlines())):
        if la != lb:
            return f"line {i + 1}: {la.decode(errors='replace').strip()[:80]} | " \
                   f"{lb.decode(errors='replace').strip()[:80]}"
    return "lengths differ"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--keep", type=Path, help="write the outputs here (default: a temp folder)")
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return 0
    base = args.keep or Path(tempfile.mkdtemp(prefix="check_blas_"))
    outputs = {}
    for name, extra in VARIANTS.items():
        out = base / name.replace("=", "_")
        out.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, **extra}
        shown = " ".join(f"{k}={v}" for k, v in extra.items()) or "(environment as it is)"
        print(f"--- {name}: {shown}", flush=True)
        done = subprocess.run([sys.executable, __file__, "--child", str(out)], env=env,
                              cwd=ROOT)
        if done.returncode:
            print(f"{name}: the child failed (exit {done.returncode})")
            return 1
        outputs[name] = files(out)
    ref_name = next(iter(VARIANTS))
    ref = outputs[ref_name]
    same = True
    for name, got in outputs.items():
        if name == ref_name:
            continue
        differ = sorted(k for k in set(ref) | set(got) if ref.get(k) != got.get(k))
        if not differ:
            print(f"{name}: identical to {ref_name} ({len(ref)} files: "
                  f"{', '.join(sorted(ref))})")
            continue
        same = same and all(k.endswith("_full.json") for k in differ)
        print(f"{name}: {len(differ)} of {len(ref)} files differ from {ref_name}:")
        for k in differ:
            note = " (last bits, information only)" if k.endswith("_full.json") else ""
            print(f"  {k}{note}: {first_difference(ref.get(k, b''), got.get(k, b''))}")
    print(f"outputs in {base}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
