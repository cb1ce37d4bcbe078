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
# changed-parameter states, 86 % without), and the robust LSTM is no worse for it.
window_box: true
