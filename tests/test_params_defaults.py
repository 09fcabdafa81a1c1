"""The package carries its defaults (issue 23, item 4): pipeline/defaults/params.yaml is the one
home of every default; the project's params.yaml is a copy of it (DVC's params deps and
`dvc exp run -S` need every key in the project file); --params FILE is laid over the defaults on
every command; `aircap ingest` and `aircap analyze` run in a folder without params.yaml."""
from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.cli import COMMANDS
from pipeline.errors import ParamsError
from pipeline.params import defaults_path, load_params, merge_params, params_file

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "raw" / "emulated"
STEP = "emu-01_20261212T0340_step_ps6_pr0.mcap"


def test_the_project_params_yaml_is_the_packaged_defaults():
    assert defaults_path().resolve() == (ROOT / "pipeline/defaults/params.yaml").resolve()
    assert (ROOT / "params.yaml").read_bytes() == defaults_path().read_bytes(), (
        "params.yaml and pipeline/defaults/params.yaml differ: change a default in "
        "pipeline/defaults/params.yaml, then `cp pipeline/defaults/params.yaml params.yaml`")


def test_a_file_is_laid_over_the_defaults(tmp_path):
    f = tmp_path / "lab.yaml"
    f.write_text("fit:\n  knee:\n    confidence: 0.9\nemulate:\n  runs: []\n")
    p = load_params(f)
    d = load_params(defaults_path())
    assert p["fit"]["knee"]["confidence"] == 0.9
    assert p["fit"]["knee"]["seed"] == d["fit"]["knee"]["seed"]      # the rest of the block
    assert p["emulate"]["runs"] == [] and p["ingest"] == d["ingest"]  # lists replaced whole
    assert merge_params(d, {}) == d
    f.write_text("")                                                  # empty: the defaults
    assert load_params(f) == d
    f.write_text("fitt:\n  knee: {}\n")
    with pytest.raises(ParamsError, match=r"lab.yaml: unknown block\(s\) fitt"):
        load_params(f)
    with pytest.raises(ParamsError, match="cannot read parameters file"):
        load_params(tmp_path / "missing.yaml")


def test_without_params_the_current_folder_s_file_else_the_defaults(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert params_file(None) == defaults_path()
    (tmp_path / "params.yaml").write_text("ingest:\n  min_samples: 7\n")
    assert params_file(None) == Path("params.yaml")
    assert load_params()["ingest"]["min_samples"] == 7


#: commands that read no parameters: `code` lists source files (the DVC stage code)
NO_PARAMS = {"code"}


def test_a_command_without_parameters_has_no_params_option():
    import importlib

    for command in NO_PARAMS:
        parser = argparse.ArgumentParser()
        importlib.import_module(COMMANDS[command][0]).add_arguments(parser)
        assert not any("--params" in a.option_strings for a in parser._actions)


@pytest.mark.parametrize("command", sorted(set(COMMANDS) - NO_PARAMS))
def test_every_command_takes_params_file(command):
    import importlib

    parser = argparse.ArgumentParser()
    importlib.import_module(COMMANDS[command][0]).add_arguments(parser)
    opt = next(a for a in parser._actions if "--params" in a.option_strings)
    # nightly's default is PROJECT/params.yaml; every other command: none given = params_file()
    assert opt.default is None


def _aircap(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "aircap"
    return subprocess.run([str(exe), *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=dict(os.environ))


def test_ingest_and_analyze_run_in_a_folder_without_params_yaml(tmp_path):
    here = tmp_path / "elsewhere"
    here.mkdir()
    logs = here / "logs"
    logs.mkdir()
    (logs / STEP).write_bytes((RAW / STEP).read_bytes())
    done = _aircap(["ingest", "logs", "--out", "ing"], here)
    assert done.returncode == 0, done.stderr
    assert (here / "ing/inventory.csv").is_file()
    done = _aircap(["analyze", "logs", "--out", "ana"], here)
    assert done.returncode == 0, done.stderr
    steps = pd.read_csv(here / "ana/steps.csv")
    assert len(steps) == 1 and steps["status"].iloc[0] == "ok"
    assert not (here / "params.yaml").exists()
    # --params FILE with one value: it is used, the rest are the defaults
    (here / "strict.yaml").write_text("ingest:\n  min_samples: 100000000\n")
    done = _aircap(["analyze", "logs", "--out", "ana2", "--params", "strict.yaml"], here)
    assert done.returncode == 1, done.stderr
    assert pd.read_csv(here / "ana2/inventory.csv")["status"].tolist() == ["rejected"]


def test_dvc_stages_whose_command_has_exit_zero_use_it():
    """Under dvc repro a stage that ran and recorded what it skipped exits 0 (dvc stops on any
    other status); exit 1 keeps its meaning when the command is used directly."""
    import importlib

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    checked = []
    for name, stage in stages.items():
        argv = shlex.split(stage["cmd"])
        assert argv[0] == "aircap"
        parser = argparse.ArgumentParser()
        importlib.import_module(COMMANDS[argv[1]][0]).add_arguments(parser)
        if any("--exit-zero" in a.option_strings for a in parser._actions):
            assert "--exit-zero" in argv, f"dvc.yaml stage {name}: {stage['cmd']}"
            checked.append(name)
    assert {"ingest", "kinematics", "fit", "validate", "report"} <= set(checked)
