# @package _global_
# The thesis's counts (the defaults of every group). Nothing to change.
scale_name: thesis
