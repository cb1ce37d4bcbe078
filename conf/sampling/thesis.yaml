# Initial states and perturbed plants for OCP data (§4.2.1).
seed: 20240601
theta_max: 0.7853981633974483   # rad (pi/4)
thetadot_max: 5.0               # rad/s
phidot_max: ${plant.wheel_speed_max}   # rad/s, initial wheel speeds up to the limit
perturbation:
  mass_frac: [0.0, 0.3]         # added mass, fraction of m_p, at the mass holder
  spring_scale: [0.8, 1.0]
  friction_scale: [0.8, 1.2]
sets:
  nominal: {n: 8000, perturbed: false}
  perturbed: {n: 15000, perturbed: true}
shard_size: 100                 # trajectories per Parquet shard
