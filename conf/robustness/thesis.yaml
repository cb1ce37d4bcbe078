# Robustness benchmark (docs/evaluation.md, "Robustness"): unfiltered random initial
# states, a parameter map, and the achievable ceiling. It runs every policy of
# evaluate.policies and evaluate.extra_policies (ocp_replay only where an optimum
# exists: the filtered protocol of the evaluate stage).
seed: 20261215
random:                  # the thesis's "500 random initial conditions" (Table 4.4)
  n: 500                 # states per set, uniform in the sampling box, not filtered
  sets: [nominal, perturbed]   # nominal plant / a plant per state from `perturbation`
  perturbation: null     # the perturbed set's ranges; null: sampling.perturbation, the training box.
                         # e.g. {mass_frac: [0.3, 0.6], spring_scale: [0.6, 0.8], friction_scale: [0.8, 1.2]}
                         # tests outside the box the networks were trained on
map:                     # the same n states on every cell of the grid
  n: 200
  mass_frac: [0.0, 0.1, 0.2, 0.3, 0.45, 0.6]   # added mass at the holder, fraction of m_p
  spring_scale: [1.0, 0.9, 0.8, 0.7, 0.6]
  friction_scale: [1.0]                        # a friction axis, e.g. [0.8, 1.0, 1.2]
  rest_offset: [0.0]                           # rad, spring rest angles theta1_0 = theta2_0
ceiling:                 # can the success criterion be met at all? (rwip.evaluation.ceiling)
  random_n: 500          # first states of each random set whose ceiling is solved (all)
  map_n: 20              # first states of each map cell whose ceiling is solved
  tighten: 0.98          # the OCP's window bounds are 98 % of the criterion's
  max_cpu_time: 4.0      # s per IPOPT call (the exact-Hessian fallback gets as much again);
                         # an undecided solve counts as not achievable
  shard_size: 50
mpc:
  random_n: 10           # first states of each random set also run under MPC (~8 s each)
compare:                 # exact McNemar tests on the same states; role names allowed
  - [robust_nn, nominal_nn]
  - [nominal_nn, lqr]
  - [robust_nn, lqr]
  - [nominal_nn, lqr_true]
  - [robust_nn, lqr_true]
