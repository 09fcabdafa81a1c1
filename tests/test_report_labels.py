"""Labels of the report (issue 27.4): human labels with units, symbols kept whole in the PDF."""
from pipeline.report.cells import param_label
from pipeline.report.render import breakable, header
from pipeline.report.tables import _trace_reason, loso_table, paper_key_text


def test_parameter_names_become_labels_with_units():
    assert param_label("B_kg_s") == "viscous friction B (kg/s)"
    assert param_label("hose_volume_r_m3") == "reservoir hose volume (m³)"
    assert param_label("coulomb_extend_n") == "Coulomb friction, extending (N)"
    assert paper_key_text("simulation.table1.B_kg_s") == "simulation, Table 1: viscous friction B (kg/s)"
    assert paper_key_text("experiment.reservoir.reservoir_volume_m3").endswith("volume (m³)")


def test_symbols_and_units_in_headers_are_not_broken():
    html = str(header("peak |v| (m/s), p_r at start (bar)"))
    assert '<span class="nw">|v|</span>' in html
    assert '<span class="nw">m/s</span>' in html
    assert '<span class="nw">p_r</span>' in html
    # run names still wrap after their underscores
    assert "<wbr>" in str(breakable("emu-01_20261212T0320_step_ps4_pr4"))


def test_trace_reason_says_before_the_first_stroke():
    r = {"nrmse": 0.126, "allowed": 0.1, "max_dev_signed": -0.00309, "unit": "m/s",
         "t_max_dev_s": 0.0, "stroke_at_max_dev": -1}
    s = _trace_reason(r)
    assert "before the first stroke" in s and "stroke -1" not in s and "v_m_s" not in s
    assert "(stroke 2)" in _trace_reason({**r, "stroke_at_max_dev": 2, "unit": "m"})


def test_loso_note_has_no_code_names():
    from types import SimpleNamespace
    fold = {"rig_id": "emu-01", "held_out_supply_gauge_pa": 4e5,
            "trained_on_supply_gauge_pa": [5e5, 6e5], "knee": [], "tau_c": []}
    inputs = SimpleNamespace(validation={"leave_one_supply_out": {
        "folds": [fold], "note": "per rig with step sweeps at >= 3 supplies: (validate.loso)"}})
    note = loso_table(inputs).note
    assert ">=" not in note and "validate." not in note and "three or more" in note


def test_stage_notes_and_variants_in_words():
    from pipeline.report.cells import plain_names
    from pipeline.report.summary import variant_text

    assert plain_names("peak_v_extend_m_s (the faster direction)") == \
        "peak speed, extend (the faster direction)"
    assert variant_text("calibrated(paper-figures)") == \
        "calibrated, starting from the parameter set paper-figures"
    assert paper_key_text("experiment.atmosphere.peak_speed_m_s.one_direction") == \
        "experiment, atmosphere, peak speed (m/s): one direction"
