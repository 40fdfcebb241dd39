# @package _global_
# The generalisation line's best recipe so far (issue #38; results/generalization.md), chosen on
# the validation split (task.layout=validation) at scale=table:
#   python recipes/offline_vf_jepa.py +experiment=generalize task=wb task.layout=random scale=table
# - a spatial world model (PLDM's shape): an 8 x 8 x 16 latent map, a residual conv predictor with
#   the action as two channels, the value distance on a head over the map; it closes the
#   predictor's gap of the flat MLP on new layouts (ladder (d) >= (c));
# - L_VF's goals from each state's own trajectory only (HILP's geometric + uniform-future mix, no
#   batch goals): a batch goal is almost always a frame of another layout, which teaches the
#   encoder "other layout = far" instead of distances within a layout. Ladder row (c) (true
#   dynamics + the learned distance) 0.52 -> 0.84, Spearman 0.49 -> 0.68 on validation layouts.
# For random layouts only: on held-out layouts (seed 0) it plans 0.38 like the table's recipe, and on
# the fixed layout it HURTS (VF_quasi 0.54 against 1.00): there the batch goals are reachable.
model:
  kind: spatial
  map_size: 8
train:
  loss:
    value:
      goals: trajectory
      p_trajgoal: 0.625
      p_futuregoal: 0.375
      num_random_goals: 0
