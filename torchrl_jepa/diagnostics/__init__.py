"""Oracle world models and costs for the planning attribution ladder
(``recipes/diagnose_planning.py``), one module per task, :mod:`.wall` and :mod:`.maze`, and the
optimal discounted value they share, :mod:`.value`.

Each piece replaces one learned part of the planner's loop by the truth (an oracle encoder that
reads the state back from the frame, the true dynamics, the true shortest-path cost, its
discounted value, the learned distance on true states), so that the success drops between rungs
say what holds success back. The Wall names are re-exported here.
"""

from torchrl_jepa.diagnostics.wall import (
    STATE_DIM,
    DiscountedValueCost,
    GeodesicCost,
    LearnedDistanceTable,
    TrueWallDynamics,
    read_wall_state,
    segment_clear,
)

__all__ = [
    "STATE_DIM",
    "DiscountedValueCost",
    "GeodesicCost",
    "LearnedDistanceTable",
    "TrueWallDynamics",
    "read_wall_state",
    "segment_clear",
]
