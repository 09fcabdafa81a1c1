"""Compare differentiators on truth with the rig's noise; prints the table in docs/kinematics.md.

Run: .venv/bin/python bench/compare_differentiators.py [--quick] [--out FILE.md]

Data, each at 100 Hz, 200 Hz and 1 kHz, position noise 0.2 mm rms then 1/6000 of 0.35 m
quantization (seeded):
  synthetic  analytic cyclic run (pipeline.analysis.kinematics_synth): 8 full strokes with
             hard end-stop impacts, cruise 0.34 / 0.30 m/s with a slow 5 % wobble;
  emu-atm    the simulator's emulated parameter set (friction, asymmetry), cyclic-atmosphere;
  emu-res    the same, cyclic-reservoir (strokes slow down, the piston stalls).
Metrics (m/s; worst of the three runs): full = RMSE over the whole run; mid = RMSE while the
piston moves between 5 % and 95 % of the stroke (where stick-slip is judged); start = RMSE over
the first 0.15 s of motion of each stroke; impact = RMSE within +-20 ms of each end-stop
impact; peak = largest |estimated / true - 1| of the peak speed of full strokes (estimate over
the 5-95 % band, as the stroke table takes it). speed = M samples/s on the 1 kHz synthetic run.

Optional rows: PyNumDiff's rtsdiff and iterative_velocity (TVRegDiff) if pynumdiff is installed
(`.venv/bin/pip install pynumdiff`; not a project dependency); skipped with a message otherwise.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import yaml

from pipeline.analysis import differentiators as D
from pipeline.analysis import velocity as V
from pipeline.analysis.kinematics_synth import measure_position, synthetic_run

ROOT = Path(__file__).resolve().parents[1]
RATES = (100.0, 200.0, 1000.0)
L = 0.35


def datasets(fs: float) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, t_s, x_true, v_true, valve) of the three runs at rate fs."""
    out = []
    run = synthetic_run(fs, n_strokes=8)
    out.append(("synthetic", run.t_s, run.x_m, run.v_m_s, run.valve))
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    model = model_params(params, "emulated")
    for name, sc in (("emu-atm", "cyclic-atmosphere"), ("emu-res", "cyclic-reservoir")):
        sim = simulate(model, scenario_specs(params, sc)[0], sample_rate_hz=fs)
        out.append((name, sim.t_s, sim.x_m, sim.v_m_s, sim.valve))
    return out


def metrics(t, x_true, v_true, valve, v_hat) -> dict[str, float]:
    e = v_hat - v_true
    fs = 1.0 / np.median(np.diff(t))

    def rmse(mask):
        return float(np.sqrt(np.nanmean(e[mask] ** 2))) if mask.any() else float("nan")

    f = x_true / L
    mid = (f > 0.05) & (f < 0.95) & (v_true != 0)
    edges = np.flatnonzero(np.diff(valve)) + 1
    bounds = list(zip(edges, list(edges[1:]) + [t.size]))
    start = np.zeros(t.size, dtype=bool)
    peak = 0.0
    for a, b in bounds:
        moving = np.flatnonzero(np.abs(v_true[a:b]) > 0)
        if moving.size:
            i0 = a + moving[0]
            start[i0:min(b, i0 + int(round(0.15 * fs)))] = True
        if abs(x_true[b - 1] - x_true[a]) >= 0.9 * L:
            band = (f[a:b] > 0.05) & (f[a:b] < 0.95)
            est = np.nanmax(np.abs(v_hat[a:b][band]))
            peak = max(peak, abs(est / np.max(np.abs(v_true[a:b])) - 1))
    imp = np.flatnonzero((np.abs(v_true[:-1]) > 0.05) & (v_true[1:] == 0))
    near = np.zeros(t.size, dtype=bool)
    k = int(round(0.02 * fs))
    for i in imp:
        near[max(0, i - k):i + k + 1] = True
    return {"full": rmse(np.isfinite(v_hat)), "mid": rmse(mid), "start": rmse(start),
            "impact": rmse(near), "peak": peak}


def methods(quick: bool):
    """(family, setting label, callable(t, x) -> v)."""
    P = V.VelocityParams()
    rows = [("numpy.gradient", "-", lambda t, x: D.gradient_diff(t, x)[1])]
    for w in (0.05, 0.1, 0.15, 0.2):
        rows.append(("Savitzky-Golay, order 2", f"{w * 1e3:.0f} ms",
                     lambda t, x, w=w: D.savgol_diff(t, x, w, 2)[1]))
    for w in (0.1, 0.2):
        rows.append(("Savitzky-Golay, order 3", f"{w * 1e3:.0f} ms",
                     lambda t, x, w=w: D.savgol_diff(t, x, w, 3)[1]))
    for fc in (4.0, 8.0, 12.0):
        rows.append(("Butterworth 2 zero-phase + gradient", f"{fc:g} Hz",
                     lambda t, x, fc=fc: D.butter_diff(t, x, fc, 2)[1]))
    for fc in (4.0, 8.0, 12.0):
        rows.append(("Kalman/RTS steady-state (vectorized)", f"{fc:g} Hz",
                     lambda t, x, fc=fc: D.rts_diff(t, x, fc)[1]))
    for wt in ((0.05, 0.2) if not quick else (0.1,)):
        rows.append(("TV-denoised difference (Chambolle)", f"weight {wt:g} m/s",
                     lambda t, x, wt=wt: D.tv_diff(t, x, wt, 2000)[1]))
    for fc in (6.0, 8.0, 12.0):
        p = V.VelocityParams(cutoff_hz=fc)
        rows.append(("**segmented (pipeline)**" if fc == P.cutoff_hz else "segmented",
                     f"{fc:g} Hz", lambda t, x, p=p: V.segmented_velocity(t, x, p).v_m_s))
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import pynumdiff.kalman_smooth as ks
            import pynumdiff.total_variation_regularization as tvr
        for lq in ((4.0, 6.0) if not quick else (5.0,)):
            rows.append(("PyNumDiff rtsdiff (order 1, fwd-bwd)", f"log q/r {lq:g}",
                         lambda t, x, lq=lq: ks.rtsdiff(x, t[1] - t[0], 1, lq, True)[1]))
        if not quick:
            rows.append(("PyNumDiff iterative_velocity (TVRegDiff)", "5 it, gamma 0.1",
                         lambda t, x: tvr.iterative_velocity(x, t[1] - t[0], 5, 0.1,
                                                             cg_maxiter=100)[1]))
    except ImportError:
        print("pynumdiff not installed: its rows are skipped "
              "(install with `.venv/bin/pip install pynumdiff`)")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer settings")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    data = {fs: datasets(fs) for fs in RATES}
    noisy = {fs: [(name, t, measure_position(x, np.random.default_rng(100 + i)), x, v, valve)
                  for i, (name, t, x, v, valve) in enumerate(data[fs])] for fs in RATES}
    lines = ["| method | setting | " + " | ".join(
        f"{int(fs)} Hz full / mid / start / impact / peak %" for fs in RATES) + " | M samples/s |",
        "|---|---|" + "---|" * len(RATES) + "---|"]
    for family, setting, f in methods(args.quick):
        cells = []
        for fs in RATES:
            worst = {"full": 0.0, "mid": 0.0, "start": 0.0, "impact": 0.0, "peak": 0.0}
            for name, t, xm, x, v, valve in noisy[fs]:
                try:
                    m = metrics(t, x, v, valve, np.asarray(f(t, xm)))
                except Exception as exc:             # a setting the method rejects here
                    m = None
                    cells.append(f"n/a ({type(exc).__name__})")
                    break
                worst = {k: max(worst[k], m[k]) for k in worst}
            else:
                cells.append(f"{worst['full']:.4f} / {worst['mid']:.4f} / {worst['start']:.4f} / "
                             f"{worst['impact']:.3f} / {100 * worst['peak']:.1f}")
        t1k, x1k = noisy[1000.0][0][1], noisy[1000.0][0][2]
        reps = []
        for _ in range(3):
            t0 = time.perf_counter()
            f(t1k, x1k)
            reps.append(time.perf_counter() - t0)
        speed = t1k.size / np.median(reps) / 1e6
        line = f"| {family} | {setting} | " + " | ".join(cells) + f" | {speed:.3g} |"
        print(line, flush=True)
        lines.append(line)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
