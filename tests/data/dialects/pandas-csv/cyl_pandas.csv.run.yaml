rig_id: emu-01
experiment: cyclic
exhaust: atmosphere
supply_gauge_pa: '500000'
stroke_m: '0.35'
bore_m: '0.0319154'
p_atm_pa: '101325'
source: emulated
run_id: emu-01_fixture_pandas-csv
notes: 'SYNTHETIC: the emulated run emu-01_20261212T0300_cyclic_atmosphere written
  in the pandas-csv layout (tests/data/dialects/make_fixtures.py)'
