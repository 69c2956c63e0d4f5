# SNAP benefit allocation (paper appendix "SNAP Allocation"); money in dollars.
defaults:
  - snap_schema
  - _self_

kind: snap
horizon: 4
data_path: null  # null: committed ACS DC quantile summary (mipriv/data/acs_dc_income_summary.json); or a PUMS CSV
bandwidth: 10000.0
noise_std: 1000.0
benefit_low: 1512.0
benefit_high: 7200.0
poverty_line: 24900.0
benefit_cost: 0.0
income_unit: 10000.0
obs_clip: 50000.0
