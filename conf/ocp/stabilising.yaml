# The default expert: the thesis's OCP with the final state weighted by each plant's own
# discrete Riccati solution, so the optimum is a stabilising feedback over the whole 4 s
# the networks imitate (docs/ocp.md, "The stabilising expert": settles 98 % of random
# changed-parameter states against the thesis OCP's 67 %, at the same solve time).
defaults:
  - thesis_4s
  - _self_
terminal: lqr
