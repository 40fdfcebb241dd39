# @package _global_
# +experiment=generalize with the layout in the world model's map, for the Wall (issue #38, lever
# 27; results/generalization.md):
#   python recipes/offline_vf_jepa.py +experiment=generalize_wall task=wb task.layout=random scale=table
# The Wall's frame has a channel that holds the layout alone (the border and the wall); with
# model.spatial_layout_grid=4 each 8 x 8 map cell carries it as 16 fixed channels (its wall
# fraction over 2 x 2-pixel squares), which the conv predictor reads and never changes. On the
# validation layouts (VF, seed 0, the same 50 problems): 0.50 -> 0.70, ladder row (c) 0.80 in
# both, so the predictor's loss falls from 0.30 to 0.10, and its one step at the wall from 0.52 to
# 0.37 of a free step. 1.33x the planning per replan. The Maze's RGB frame has no such channel:
# use +experiment=generalize there.
defaults:
  - generalize
  - _self_

model:
  spatial_layout_grid: 4
