# Rules that keep a generated trajectory (documented in rwip.data.filtering).
require_converged: true
max_constraint_violation: 1.0e-4   # bound violation allowed, in the bound's units
final:
  window: 0.5          # s at the end of the horizon
  theta_max: 0.035     # rad (2°), same as the evaluation's success criterion
  thetadot_max: 0.1    # rad/s
cost_outlier_mad: 10.0  # reject costs beyond median + k·MAD (log cost); null to disable
test_size: 500          # held-out clean trajectories per set (thesis)
seed: 7
