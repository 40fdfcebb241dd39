"""The examples/ scripts run and show what they claim (a stock TorchRL pipeline, your own
env, keys and modules)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import jepa_losses_own_modules  # noqa: E402
import planner_policy_rollout  # noqa: E402
import value_distance_grid  # noqa: E402


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
def test_value_distance_grid_learns_the_shortest_path_distance():
    """From Collector data in a stock replay buffer, L_VF beats the raw observations' distance,
    most of all across the wall (where the Euclidean one is wrong)."""
    result = value_distance_grid.main(["--steps", "1500"])
    assert result["spearman"] >= result["raw_spearman"] + 0.05, result
    assert result["spearman_across_wall"] >= result["raw_spearman_across_wall"] + 0.1, result


@pytest.mark.usefixtures("one_thread")
def test_jepa_losses_train_your_own_encoder_and_one_step_predictor():
    result = jepa_losses_own_modules.main(["--steps", "300", "--frames", "10240"])
    assert result["relative_error_last"] < 0.3, result
    assert result["relative_error_last"] < result["relative_error_first"] / 10, result


def test_the_planner_is_a_policy_of_env_rollout_on_a_real_env():
    result = planner_policy_rollout.main()
    assert result["success"] and result["final_distance"] < 0.05, result
    assert result["steps"] < 60  # the episode ended on success, not on time
