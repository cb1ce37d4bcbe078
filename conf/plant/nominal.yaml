# Nominal plant: thesis Table 4.1 with rwip's errata (docs/errata.md).
# source: "identified" makes downstream stages use data/identify/plant.yaml (the
# identify stage's output) as the nominal plant; "config" uses `params` below.
source: identified
params:
  m_p: 1.49          # kg, whole pendulum (Table 4.1)
  l_p: 0.31          # m, COM height above the pivot
  I_p: [[0.19, 0.0, 0.0], [0.0, 0.19, 0.0], [0.0, 0.0, 0.01]]  # kg m², about the pivot (Fig 4-1)
  k1: 12.5           # N m/rad on theta1
  k2: 6.9            # N m/rad on theta2
  theta1_0: 0.0      # rad, spring rest angle
  theta2_0: 0.0
  b1: 0.09           # N m s/rad on theta1
  b2: 0.12           # N m s/rad on theta2
  b_w1: 1.11e-4      # N m s/rad, wheel 1
  b_w2: 0.94e-4      # N m s/rad, wheel 2
  K: 0.130           # N m/A, motor torque constant
  I_w: 7.53e-4       # kg m², wheel spin inertia (Table 4.1's 0.753e-4 is a typo, docs/errata.md E1)
  I_wt: 3.95e-4      # kg m², wheel transverse inertia
  I_rotor: 1.81e-5   # kg m², motor rotor (EC 45, 181 g cm²)
  alpha: 1.5707963267948966  # rad, angle between the wheel axes
  g: 9.81            # m/s²
mass_holder_height: 0.31  # m above the pivot, where added masses sit (§2.2)
i_max: 3.0                # A, current limit of the drives
wheel_speed_max: 300.0    # rad/s, wheel speed limit
