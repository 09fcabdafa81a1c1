from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_vendored_paper_reference_matches_the_shared_original():
    shared = ROOT.parent / "shared" / "docs" / "paper-reference.yaml"
    ours = ROOT / "reference" / "paper-reference.yaml"
    data = yaml.safe_load(ours.read_text())
    assert data["experiment"]["step"]["c_re"] == 0.5
    assert data["simulation"]["table1"]["Av_m2"] == 2.5e-6
    if shared.exists():
        assert ours.read_bytes() == shared.read_bytes()
