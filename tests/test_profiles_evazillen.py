"""The shipped profile `evazillen-friction` reads the real CC0 measurements of
EvaZillen/3D-printed-pneumatic-actuator (tests/data/evazillen/, fetched by the `realkin`
work; source and licence in its README.md) into the same table as the direct mapping of
/work/briefs/contract-data.md: t_s = col1/1000, x_m = col5/1000, p_a_pa = col6 bar gauge +
atmosphere, no p_b/p_s/p_r, the valve derived from the motion (marked so)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.formats.parquet import read_run
from pipeline.formats.profile import resolve_profile
from pipeline.ingest import IngestParams, ingest_paths
from pipeline.schema import P_ATM_DEFAULT_PA, PA_PER_BAR

DATA = Path(__file__).resolve().parent / "data" / "evazillen"
FILES = {"O-ring_3bar.csv": 300000, "KDN_7bar.csv": 700000}

pytestmark = pytest.mark.skipif(not (DATA / "O-ring_3bar.csv").is_file(),
                                reason="tests/data/evazillen (from the realkin branch) not here")


def test_evazillen_friction_profile_reads_the_real_files(tmp_path):
    for name, supply in FILES.items():
        shutil.copy(DATA / name, tmp_path / name)
        (tmp_path / f"{name}.run.yaml").write_text(f"supply_gauge_pa: {supply}\n")
    summary = ingest_paths([tmp_path], tmp_path / "out", IngestParams(),
                           profile=resolve_profile("evazillen-friction"))
    inv = summary.inventory.set_index("run_id")
    assert (inv["status"] == "ok").all(), inv["reason"].tolist()
    assert inv.loc["evazillen_O-ring_3bar", "n_samples"] == 7834
    assert inv.loc["evazillen_O-ring_3bar", "longest_gap_s"] == pytest.approx(2.66, abs=0.01)
    for name in FILES:
        raw = np.loadtxt(DATA / name)
        meta, s = read_run(tmp_path / "out" / "runs" / f"evazillen_{Path(name).stem}.parquet")
        assert meta["valve_source"] == "derived-from-motion" and float(meta["stroke_m"]) == 0.04
        np.testing.assert_allclose(s["t_s"], raw[:, 0] / 1e3, atol=1e-9)
        np.testing.assert_allclose(s["x_m"], raw[:, 4] / 1e3, atol=1e-12)
        np.testing.assert_allclose(s["p_a_pa"], raw[:, 5] * PA_PER_BAR + P_ATM_DEFAULT_PA)
        assert s[["p_b_pa", "p_r_pa", "p_s_pa"]].isna().all().all()
        # what a person reads from the plot: 10 strokes out and 10 back, each about 40 mm
        valve, x = s["valve"].to_numpy(), s["x_m"].to_numpy()
        edges = np.flatnonzero(np.diff(valve)) + 1
        assert len(edges) == 20 and valve[0] == 0
        bounds = np.r_[edges, valve.size - 1]
        for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            travel = x[b] - x[a]
            assert (travel > 0.03) if valve[a] == 1 else (travel < -0.03), (name, k, travel)
