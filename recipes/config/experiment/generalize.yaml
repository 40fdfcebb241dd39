# @package _global_
# The generalisation line's best recipe so far (issue #38; results/generalization.md), chosen on
# the validation split (task.layout=validation) at scale=table:
#   python recipes/offline_vf_jepa.py +experiment=generalize task=wb task.layout=random scale=table
# - a spatial world model (PLDM's shape): an 8 x 8 x 16 latent map, a residual conv predictor with
#   the action as two channels, the value distance on a head over the map; it closes the
#   predictor's gap of the flat MLP on new layouts (ladder (d) >= (c));
# - L_VF's goals from each state's own layout, never from another one (HILP's relabelling: 0.625
#   geometric offsets along the trajectory, the other 0.375 uniform over the frames of the
#   trajectories of the state's layout; no batch goals). A batch goal is almost always a frame of
#   another layout, which teaches the encoder "other layout = far" instead of distances within a
#   layout. On validation layouts (seed 0): Spearman 0.49 -> 0.81, ladder row (c) 0.52 -> 0.80
#   (25 / 50 problems); success 0.40 -> 0.42: the predictor is what holds it back now.
# On the fixed layout the layout is the whole dataset, so the random goals are the dataset's:
# VF_quasi 0.94, Spearman 0.94 (Table 2: 1.00, 0.95; own-trajectory goals only: 0.54, 0.36).
# data.source=stream (trajectories generated while training, 7500 over a run) gave 0.56 at seed 0
# and 0.34 at seed 1 (pooled 0.45 against 0.42 from disk, within noise): not the default.
# - a wider conv predictor (64 hidden channels instead of 32): on the same encoders and problems
#   0.56 -> 0.68 (seed 0) and 0.34 -> 0.42 (seed 1), pooled 0.45 -> 0.55; ~3x the planning cost
#   (evaluation 12-14 min against 4-6 on one AVX2 core); the predictor's error relative to the
#   true step 0.62 -> 0.48 (seed 0). The fixed layout is not rerun with it yet.
model:
  kind: spatial
  map_size: 8
  spatial_predictor_channels: 64
train:
  loss:
    value:
      goals: trajectory
      p_trajgoal: 0.625
      p_futuregoal: 0.0
      random_goals: layout
      num_random_goals: 0
