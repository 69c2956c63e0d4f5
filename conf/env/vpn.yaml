# Private internet connection (paper 5.1 and the "Internet Connectivity" table).
defaults:
  - vpn_schema
  - _self_

kind: vpn
n_mirrors: 4
horizon: 10
r_star: 1.0
r_minus: 0.5
r_vpn: 0.9
