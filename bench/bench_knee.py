"""curve_knee (the C_re interval's Monte Carlo draws) of an old commit against this tree's, in one
process, alternating (issue 29: a knee parameter's `dvc exp run` recomputes every knee curve).

    .venv/bin/python bench/bench_knee.py [--base 7db9a13] [--rounds 5] [--calls 20]

The base commit's pipeline/analysis/kneecurve.py is loaded from git (`git show`) as a module of
its own (it imports only knee_params and schema, taken from this tree); this tree's is
pipeline.analysis.kneecurve. Both get the same curves: seeded random level sets of 6-12 p_r0
levels (flat then rising, se and p_r0 errors as the shipped steps have), 400 draws, slowdowns
0.02 / 0.05 / 0.1, each call with its own seeded generator, so both compute the same draws.
Printed per round: CPU ms per call for each and their ratio; then the medians, the largest
difference between the two codes' knees and interval ends (relative), and the one-time cost
of this tree's first knee in a fresh process (numba's import and its cached machine code).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.analysis import kneecurve as new  # noqa: E402


def load_base(commit: str):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:pipeline/analysis/kneecurve.py"],
                         capture_output=True, text=True, check=True).stdout
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"aircap_kneecurve_{commit}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"kneecurve_{commit}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def curves(n: int, seed: int = 5) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        k = int(rng.integers(6, 13))
        p = np.unique(np.sort(rng.uniform(0.0, 6e5, k)))
        knee = rng.uniform(2e5, 4.5e5)
        v = 0.7 + 0.005 * rng.standard_normal(p.size) + np.where(
            p > knee, (p - knee) / 1e5 * rng.uniform(0.05, 0.5), 0.0)
        se = np.abs(rng.normal(0.01, 0.004, p.size))
        cen = np.zeros(p.size, bool)
        pse = np.abs(rng.normal(2e3, 1e3, p.size))
        flat = p <= 0.3 * 6e5
        if flat.sum() >= 2:
            out.append((p, v, se, cen, pse, flat, float(rng.choice([0.02, 0.05, 0.1]))))
    return out


def run(mod, cs, seed0: int):
    kw = dict(draws=400, confidence=0.95, se_scale=1.0, max_interp_c_re=0.01)
    res = []
    t = time.process_time()
    for i, (p, v, se, cen, pse, flat, s) in enumerate(cs):
        res.append(mod.curve_knee(p, v, se, cen, pse, flat, 6e5, s,
                                  rng=np.random.default_rng(seed0 + i), **kw))
    return (time.process_time() - t) / len(cs), res


def first_knee_cost() -> float:
    code = ("import time, numpy as np; t = time.process_time(); "
            "from pipeline.analysis import kneecurve as kc; "
            "kc._crossings(np.linspace(0, 4e5, 9), np.linspace(0.7, 1.3, 9), np.full(9, 0.01), "
            "np.arange(9) < 3, 0.05); print(time.process_time() - t)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT))).stdout
    return float(out.strip())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="7db9a13")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args(argv)
    old = load_base(args.base)
    cs = curves(args.calls)
    run(new, cs[:1], 0)                       # numba's cached code loaded before timing
    print(f"curve_knee, {args.calls} curves x 400 draws; base {args.base} vs this tree; "
          f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    t_old, t_new, worst = [], [], 0.0
    for r in range(args.rounds):
        order = [(old, t_old), (new, t_new)] if r % 2 == 0 else [(new, t_new), (old, t_old)]
        got = {}
        for mod, acc in order:
            dt, res = run(mod, cs, 1000 * r)
            acc.append(dt)
            got[mod] = res
        for a, b in zip(got[old], got[new]):
            for f in ("knee_pa", "knee_lo_pa", "knee_hi_pa"):
                x, y = getattr(a, f), getattr(b, f)
                if np.isfinite(x) and np.isfinite(y):
                    worst = max(worst, abs(x - y) / max(abs(x), 1e-300))
        print(f"  round {r + 1}: base {t_old[-1] * 1e3:8.2f} ms, tree {t_new[-1] * 1e3:6.2f} ms "
              f"per call ({t_old[-1] / t_new[-1]:.0f}x)")
    mo, mn = statistics.median(t_old), statistics.median(t_new)
    print(f"median: base {mo * 1e3:.2f} ms, tree {mn * 1e3:.2f} ms per curve_knee: {mo / mn:.0f}x; "
          f"largest relative difference of knee / interval ends {worst:.1e}")
    print(f"this tree's first knee in a fresh process (numba import + cached code): "
          f"{first_knee_cost():.2f} s CPU; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
