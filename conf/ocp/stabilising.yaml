# The default expert: the thesis's OCP with the final state weighted by each plant's own
# discrete Riccati solution, so the optimum is a stabilising feedback over the whole 4 s
# the networks imitate (docs/ocp.md, "The stabilising expert": settles 98 % of random
# changed-parameter states against the thesis OCP's 67 %, at the same solve time).
defaults:
  - thesis_4s
  - _self_
terminal: lqr
# The optimum bounded to filter.final's window wherever it can be (docs/ocp.md): the
# filter then rejects only states the ceiling finds unachievable (agreement 100 % on 300
# changed-parameter states, 86 % without).
window_box: true
# The expert optimises the angles and their rates 20 times harder than the thesis's Q
# (every reported cost stays the thesis's): its stationary feedback, the part a state-
# feedback network can imitate, then settles in time on the soft, heavy plants without
# the window bound (100 % of 100 random changed-parameter states against 91 %, at +0.5 %
# of the thesis's cost; x5: 94 %). docs/ocp.md, "The expert's feedback is too slow".
expert_Q: [1.0e6, 1.0e6, 1.0e4, 2.0e3, 1.0e-2, 1.0e-2]
