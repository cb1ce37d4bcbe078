# The thesis's exact OCP (§4.2.1; docs/ocp.md): 4 s, no terminal cost. `ocp=thesis_4s`
# reproduces the thesis's data; the default `ocp=stabilising` adds the terminal weight.
horizon: 4.0        # s
dt: 0.01            # s, RK4 interval
rk4_substeps: 1
terminal: none      # none: the thesis's cost | lqr: x_N weighted by the plant's own Riccati P (docs/ocp.md)
Q: [5.0e4, 5.0e4, 500.0, 100.0, 1.0e-2, 1.0e-2]
R: [1.0e-5, 1.0e-5]
expert_Q: null      # the expert's state weights if not Q (the reported cost is always Q's; docs/ocp.md)
u_max: ${plant.i_max}               # A, the drives' current limit
phidot_max: ${plant.wheel_speed_max} # rad/s, the wheels' speed limit
solver: ipopt_gn    # ipopt_gn | ipopt_exact | sqp_hpipm | opti_naive (benchmark baseline); see docs/ocp.md
tol: 1.0e-6
max_iter: 500
max_cpu_time: 120.0 # s per solve
compile: true       # compile the NLP functions to a shared library
guess: lqr          # lqr | zero
fallback: exact      # ipopt_gn: a solve not converged in 100 iterations is finished with the exact Hessian
window_box: false   # true: the data's optimum must settle in filter.final's window (as bounds), where it can
window_tighten: 0.98 # the bounds are 98 % of filter.final's
