# Rules that keep a generated trajectory (documented in rwip.data.filtering).
require_converged: true
max_constraint_violation: 1.0e-4   # bound violation allowed, in the bound's units
final:                 # a kept optimum settles as a successful closed loop does (evaluate.success)
  window: ${evaluate.success.window}             # s at the end of the horizon
  theta_max: ${evaluate.success.theta_max}       # rad
  thetadot_max: ${evaluate.success.thetadot_max} # rad/s
cost_outlier_mad: 10.0  # reject costs beyond median + k·MAD (log cost); null to disable
test_size: 500          # held-out clean trajectories per set (thesis)
seed: 7
