"""Are the velocity's bits unchanged? Save segmented_velocity's outputs, or compare with a save.

Run:  .venv/bin/python bench/velocity_bits.py --save FILE.npz      (with the old code)
      .venv/bin/python bench/velocity_bits.py --compare FILE.npz   (with the new code)

To save with another version's code, put its tree first on the path, e.g.
`git archive OLD pipeline | tar -x -C /tmp/old && PYTHONPATH=/tmp/old .venv/bin/python
bench/velocity_bits.py --save /tmp/old.npz`. The cases (SYNTHETIC data, seeded): one hour at
1 kHz (the throughput benchmark's data) with 1 and 2 threads; analytic runs at 100 Hz, 200 Hz
and 1 kHz with filter orders 1-4 and cut-offs 4-15 Hz; runs with gaps, dropouts, uneven steps
and short segments; a run whose pieces have many lengths. Compared are x_hat, v, flags, the
breaks and the noise floor, exactly (array_equal; NaN equal to NaN): "bit-identical" means
these, on one machine. Exit 1 on any difference, listing the cases.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(1, str(Path(__file__).resolve().parent))
from bench_velocity import make_data  # noqa: E402

from pipeline.analysis.kinematics_synth import measure_position, synthetic_run  # noqa: E402
from pipeline.analysis.velocity import VelocityParams, segmented_velocity  # noqa: E402


def cases():
    """(name, t_s, x_m, params, workers) of every case."""
    t, x = make_data(3_600_000)
    yield "hour-1k-1thread", t, x, VelocityParams(), 1
    yield "hour-1k-2threads", t, x, VelocityParams(), 2
    rng = np.random.default_rng(7)
    for fs in (100.0, 200.0, 1000.0):
        run = synthetic_run(fs, n_strokes=8)
        xm = measure_position(run.x_m, np.random.default_rng(int(fs)))
        for order in (1, 2, 3, 4):
            for fc in (4.0, 8.0, 15.0 if fs > 100 else 12.0):
                yield (f"synthetic-{fs:g}Hz-order{order}-{fc:g}Hz", run.t_s, xm,
                       VelocityParams(filter_order=order, cutoff_hz=fc), 1)
        # gaps, dropouts, a short segment
        tg = run.t_s.copy()
        n = tg.size
        tg[n // 3:] += 0.5
        tg[n // 2:] += 7.0 / fs
        xg = xm.copy()
        xg[n // 4:n // 4 + 5] = np.nan
        xg[2 * n // 3] = np.nan
        xg[2 * n // 3 + 3] = np.nan
        yield f"gaps-dropouts-{fs:g}Hz", tg, xg, VelocityParams(), 1
        # uneven steps (jitter of 5 %, a few of 40 %)
        steps = np.full(n - 1, 1.0 / fs) * (1 + 0.05 * rng.uniform(-1, 1, n - 1))
        steps[::97] *= 1.4
        tu = np.concatenate([[0.0], np.cumsum(steps)])
        yield f"uneven-{fs:g}Hz", tu, xm, VelocityParams(), 1
    # many piece lengths: breaks everywhere (low jump threshold)
    run = synthetic_run(1000.0, n_strokes=20)
    xm = measure_position(run.x_m, np.random.default_rng(3))
    yield "many-pieces", run.t_s, xm, VelocityParams(break_jump_m_s=0.03,
                                                      break_end_zone_fraction=0.5), 2


def outputs(t, x, params, workers) -> dict[str, np.ndarray]:
    r = segmented_velocity(t, x, params, workers=workers)
    return {"x_hat": r.x_hat_m, "v": r.v_m_s, "flags": r.flags, "breaks": r.breaks,
            "floor": np.array([r.noise_floor_m_s, r.still_s, r.x_noise_m])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--compare", type=Path)
    args = ap.parse_args()
    if args.save:
        arrays = {}
        for name, t, x, p, w in cases():
            for k, v in outputs(t, x, p, w).items():
                arrays[f"{name}/{k}"] = v
        np.savez(args.save, **arrays)
        print(f"saved {len(arrays)} arrays to {args.save}")
        return 0
    ref = np.load(args.compare)
    bad, n = [], 0
    for name, t, x, p, w in cases():
        for k, v in outputs(t, x, p, w).items():
            n += 1
            r = ref[f"{name}/{k}"]
            if r.shape != v.shape or not np.array_equal(r, v, equal_nan=r.dtype.kind == "f"):
                diff = (np.nanmax(np.abs(r - v)) if r.shape == v.shape and r.dtype.kind == "f"
                        else "shape/values")
                bad.append(f"{name}/{k}: differs ({diff})")
    print(f"{n} arrays compared with {args.compare}: "
          f"{'all bit-identical' if not bad else str(len(bad)) + ' differ'}")
    for b in bad:
        print("  " + b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
