# The thesis's published numbers: the ONLY hand-typed values in the report.
# Source: ../shared/seeds/000_fdda145eb4eed645.txt (tables and text of chapter 4).
table_4_1:   # nominal system parameters (value, unit)
  m_p: [1.49, kg]
  l_p: [0.31, m]
  k1: [12.5, N m/rad]
  k2: [6.9, N m/rad]
  b1: [0.09, N m s/rad]
  b2: [0.12, N m s/rad]
  b_w1: [1.11e-4, N m s/rad]
  b_w2: [0.94e-4, N m s/rad]
  K: [0.130, N m/A]
  I_p: [0.19, kg m²]
  I_w: [0.753e-4, kg m²]     # a factor-10 typo (docs/errata.md E1); rwip uses 7.53e-4
table_4_2:   # FNN nominal NN: failures out of 100 (two runs printed)
  n: 100
  failures:
    nominal: [2, 2]
    perturbed: [56, 68]
table_4_3:   # RNN nominal NN: failures out of 100 (two runs printed)
  n: 100
  failures:
    nominal: [3, 12]
    perturbed: [56, 70]
table_4_4:   # successes out of 500
  n: 500
  successes:
    nominal_nn: {nominal: 478, perturbed: 233}
    robust_nn: {nominal: 482, perturbed: 420}
cost_ratio_mean:   # Fig 4-5 text
  nominal_nn: 1.17
  robust_nn: 1.28
cost_ratio_std: 0.2
table_4_5:   # rig successes out of 10, by added mass (g)
  n: 10
  masses_g: [0, 100, 200, 300]
  successes:
    nominal_nn: [10, 6, 4, 0]
    robust_nn: [10, 9, 5, 0]
table_4_6:   # rig average cost (x1e-4), by added mass (g)
  scale: 1.0e-4
  masses_g: [0, 100, 200, 300]
  cost:
    nominal_nn: [21.65, 26.27, 28.64, 29.46]
    robust_nn: [21.99, 22.83, 26.31, 27.32]
data_counts:   # §4.2.1
  nominal: {generated: 8000, kept: 5300}
  perturbed: {generated: 15000, kept: 8000}
  test_per_set: 500
training:   # §4.2.2-4.2.3: trajectories each network was trained on, and epochs
  nominal_nn: {nominal: 4800, epochs: 100}
  robust_nn: {nominal: 2000, perturbed: 7000}
