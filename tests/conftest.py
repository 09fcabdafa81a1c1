from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def params():
    from pipeline.params import load_params

    return load_params(ROOT / "params.yaml")
