"""The stochastic Wall's ladder oracles and value quality: noise particles (today's oracles at
σ = 0, the configured noise, seeded), an expected cost that ranks plans unlike the mean path, and
value quality against the expected value where a door may be closed."""

from types import SimpleNamespace

import pytest
import torch

from torchrl_jepa import MPPIPlanner, evaluate, get_task
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.experiment import value_quality
from torchrl_jepa.tasks.oracles import discounted_cost
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall import wall_value_quality
from torchrl_jepa.tasks.wall.oracles import (
    STATE_DIM,
    DiscountedValueCost,
    GeodesicCost,
    LearnedDistanceTable,
    TrueWallDynamics,
    read_wall_state,
)
from torchrl_jepa.tasks.wall.particles import (
    PARTICLES,
    NoisyWallDynamics,
    ParticleCost,
    ParticleWallState,
    particle_state_dim,
)
from torchrl_jepa.tasks.wall.quality import VALUE_REFERENCE, expected_reaching_cost

BOUND = 3.6  # WB's action bound


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _frames(positions, layout=wall.PLDM_LAYOUT):
    positions = torch.as_tensor(positions, dtype=torch.float32).reshape(-1, 2)
    return wall.render(positions, torch.tensor([layout]).expand(len(positions), 2))


def _centroid(pixels):  # a smooth "learned" encoder for the row-(c) table
    return read_wall_state(pixels)[:, :2]


def _euclid(a, b):
    return (a - b).norm(dim=-1)


def _envs(noise, particles):
    """Today's oracle env and the particle one over the geodesic cost."""
    today = LatentGoalEnv(TrueWallDynamics(BOUND), GeodesicCost(), STATE_DIM, action_bound=BOUND)
    noisy = LatentGoalEnv(
        NoisyWallDynamics(BOUND, noise, particles),
        ParticleCost(GeodesicCost(), particles),
        particle_state_dim(particles),
        action_bound=BOUND,
    )
    return today, noisy


def test_planning_oracles_are_todays_at_zero_noise_and_particles_above():
    problems = get_task("wb").evaluation_problems(2, seed=0)
    kwargs = dict(problems=problems, action_norm=2.0, grid_step=4.0)
    today = get_task("wb").planning_oracles(_centroid, _euclid, 0.93, **kwargs)
    assert today.read_state is read_wall_state and today.state_dim == STATE_DIM == 8
    assert type(today.dynamics) is TrueWallDynamics and type(today.geodesic) is GeodesicCost
    assert type(today.discounted) is DiscountedValueCost
    assert type(today.table) is LearnedDistanceTable
    noisy = get_task("wb", noise=0.5).planning_oracles(_centroid, _euclid, 0.93, **kwargs)
    assert isinstance(noisy.read_state, ParticleWallState)
    assert noisy.state_dim == particle_state_dim(PARTICLES) == 2 * PARTICLES + 8
    assert noisy.dynamics.noise == 0.5 and noisy.dynamics.max_norm == BOUND
    assert all(isinstance(c, ParticleCost) for c in (noisy.geodesic, noisy.discounted, noisy.table))
    assert noisy.table.grid_step == 4.0 and noisy.table_error.keys() == today.table_error.keys()
    z = noisy.read_state(wall.render(problems.start, problems.layouts))
    g = noisy.read_state(wall.render(problems.goal, problems.layouts))
    actions = torch.full((2, 5, 2), 1.0)
    for cost in (noisy.geodesic, noisy.discounted, noisy.table):  # rows (a)-(c) imagine
        env = LatentGoalEnv(noisy.dynamics, cost, noisy.state_dim, action_bound=BOUND)
        assert torch.isfinite(env.imagine(z, actions, g)).all()
    door = get_task("wb", door_closed=0.5).planning_oracles(_centroid, _euclid, 0.93, **kwargs)
    assert door.state_dim == STATE_DIM and type(door.dynamics) is TrueWallDynamics


def test_particles_at_zero_noise_are_todays_oracles():
    problems = get_task("wb", layout="random").evaluation_problems(30, seed=3)
    pix, goal_pix = (
        wall.render(problems.start, problems.layouts),
        wall.render(problems.goal, problems.layouts),
    )
    z8, g8 = read_wall_state(pix), read_wall_state(goal_pix)
    actions = torch.randn(30, 12, 2, generator=torch.Generator().manual_seed(0)) * 3
    today, _ = _envs(0.0, 1)
    actions = today.project_action(actions)
    for m in (1, PARTICLES):
        encode = ParticleWallState(m)
        z, g = encode(pix), encode(goal_pix)
        assert z.shape == (30, 2 * m + 8) and torch.equal(z[:, 2 * m : 2 * m + 6], z8[:, 2:])
        assert torch.equal(z[:, : 2 * m], z8[:, :2].repeat(1, m)) and (z[:, -1] == 0).all()
        step = NoisyWallDynamics(BOUND, 0.0, m)(z, actions[:, 0])
        one = TrueWallDynamics(BOUND)(z8, actions[:, 0])[:, :2]
        assert all(torch.equal(step[:, 2 * k : 2 * k + 2], one) for k in range(m))
        costs = _envs(0.0, m)[1].imagine(z, actions, g)
        expected = today.imagine(z8, actions, g8)
        value = ParticleCost(DiscountedValueCost(0.93, 2.0), m)(z, g)
        if m == 1:  # bit for bit
            assert torch.equal(costs, expected)
            assert torch.equal(value, DiscountedValueCost(0.93, 2.0)(z8, g8))
        else:  # the mean of M equal costs, to float rounding
            assert torch.allclose(costs, expected, rtol=1e-6, atol=1e-5)


def _interior(positions, margin):
    x, y = positions[..., 0], positions[..., 1]
    lo, hi = wall.FREE_LO + margin, wall.FREE_HI - margin
    away = (x - wall.PLDM_LAYOUT[0]).abs() > wall.WALL_THICKNESS / 2 + margin
    return (x > lo) & (x < hi) & (y > lo) & (y < hi) & away


def test_particle_noise_has_the_configured_statistics():
    sigma, m, n = 0.5, PARTICLES, 2000
    gen = torch.Generator().manual_seed(1)
    layouts = torch.tensor([wall.PLDM_LAYOUT]).expand(n, 2)
    start = wall.sample_free_positions(layouts, gen)
    start = start[_interior(start, BOUND + 5 * sigma)]  # no step from here can collide
    z = ParticleWallState(m)(_frames(start))
    dynamics = NoisyWallDynamics(BOUND, sigma, m)
    residuals = []
    for t in range(6):  # six steps of each scenario
        action = wall.clip_action_norm(3 * torch.randn(len(z), 2, generator=gen), BOUND)
        nxt = dynamics(z.index_fill(1, torch.tensor([2 * m + 7]), float(t)), action)
        assert torch.equal(nxt[:, 2 * m : -1], z[:, 2 * m : -1]) and (nxt[:, -1] == t + 1).all()
        moved = nxt[:, : 2 * m] - z[:, : 2 * m]
        residuals.append((moved - action.repeat(1, m)).reshape(len(z), m, 2))
    eps = torch.stack(residuals)  # [t, N, M, 2]
    assert len(z) > 800  # measured: 942 frames (433 scenario sets)
    assert eps.mean((0, 1, 2)).abs().max() < 0.03  # measured 0.011, -0.003 (std error 0.008)
    assert torch.allclose(eps.flatten(0, 2).std(0), torch.full((2,), sigma), rtol=0.03)
    across = torch.corrcoef(eps[..., 0].flatten(0, 1).T)  # [M, M]: particles are independent
    assert (across - torch.eye(m)).abs().max() < 0.1  # measured 0.059 (std error 0.02)
    steps = torch.corrcoef(eps[..., 0].flatten(1))  # [t, t]: so are the steps
    assert (steps - torch.eye(6)).abs().max() < 0.1  # measured 0.038


def test_particles_are_seeded_and_keyed_by_the_frame():
    start = wall.sample_free_positions(
        torch.tensor([wall.PLDM_LAYOUT]).expand(2000, 2), torch.Generator().manual_seed(2)
    )
    z = ParticleWallState()(_frames(start))
    keys = z[:, -2]
    assert len(torch.unique(keys)) > 450, "frames spread over the 512 scenario sets"
    assert torch.equal(ParticleWallState()(_frames(start[:5])), z[:5]), "a function of the frame"
    action = torch.ones(2000, 2)
    a, b = NoisyWallDynamics(BOUND, 0.5)(z, action), NoisyWallDynamics(BOUND, 0.5)(z, action)
    assert torch.equal(a, b)
    assert not torch.equal(a, NoisyWallDynamics(BOUND, 0.5, seed=1)(z, action))
    # the K candidates of one problem meet the same noise: equal actions, equal particles
    twice = NoisyWallDynamics(BOUND, 0.5)(z[:1].expand(3, -1), action[:3])
    assert torch.equal(twice[0], twice[1]) and torch.equal(twice[0], a[0])


def _path(points, length):
    """Actions along ``points`` (steps <= 3.6 px), then zeros up to ``length``."""
    actions = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        d = torch.tensor(b) - torch.tensor(a)
        n = int(torch.ceil(d.norm() / BOUND))
        actions += [d / n] * n
    return torch.cat([torch.stack(actions), torch.zeros(length - len(actions), 2)])


def test_expected_cost_prefers_the_door_middle_where_the_mean_path_hugs_its_edge():
    """PLDM's door spans y 5.5-14.5 at x 30.5-33.5; from (24, 22) to (40, 22) the mean path is
    shortest 0.5 px under the door's lower corners (7 steps against 9 through its middle), but
    with σ = 0.5 px per step half of the particles catch a corner and stay behind the wall."""
    start, goal = (24.0, 22.0), (40.0, 22.0)
    hug = _path([start, (30.5, 14.0), (33.5, 14.0), goal], 14)
    middle = _path([start, (30.5, 10.0), (33.5, 10.0), goal], 14)
    actions = torch.stack([hug, middle])
    today, noisy = _envs(0.5, PARTICLES)
    z8, g8 = read_wall_state(_frames([start] * 2)), read_wall_state(_frames([goal] * 2))
    mean_path = today.imagine(z8, actions, g8).sum(-1)
    encode = ParticleWallState()
    z, g = encode(_frames([start] * 2)), encode(_frames([goal] * 2))
    expected = noisy.imagine(z, actions, g).sum(-1)  # the start frame's scenario set
    assert mean_path[0] < mean_path[1] - 20  # measured: 69.0 against 100.3
    assert expected[1] < expected[0] - 10  # measured: 107.1 against 125.1
    many = z.repeat(64, 1)
    many[:, -2] = torch.arange(64.0).repeat_interleave(2)  # both plans in 64 scenario sets
    expected = noisy.imagine(many, actions.repeat(64, 1, 1), g[:1]).sum(-1).reshape(64, 2).mean(0)
    assert expected[1] < expected[0] - 20  # 64 scenario sets (512 particles): 115.2 against 155.3


def test_mppi_and_the_closed_loop_on_the_particle_oracles_are_reproducible():
    task = get_task("wb", noise=0.5)
    problems = task.evaluation_problems(3, seed=0)
    encode = ParticleWallState()
    z = encode(wall.render(problems.start, problems.layouts))
    g = encode(wall.render(problems.goal, problems.layouts))
    env = _envs(0.5, PARTICLES)[1]

    def planner():
        return MPPIPlanner(env, "wall_wb", seed=0, num_samples=64, horizon=16)

    plans = [planner().plan(z, g) for _ in range(2)]
    assert plans[0].shape == (3, 16, 2) and torch.equal(plans[0], plans[1])
    runs = [
        evaluate(task, encode, planner(), episodes=2, seed=5, replan_every=8, progress=False)
        for _ in range(2)
    ]
    assert torch.equal(runs[0].positions, runs[1].positions)


# ---- value quality against the expected value


def _true_state(pixels):  # (x, y, wall_x, door_y), read back
    return read_wall_state(pixels)[:, :4]


def _geodesic(zs, zg):
    return wall.geodesic_distance(zs[:, :2], zg[:, :2], zs[:, 2:4].round().long())


def _cross(zs, zg):
    lay = zs[:, 2:4].round().long()
    return wall.side_of_wall(zs[:, :2], lay) != wall.side_of_wall(zg[:, :2], lay)


GAMMA, STEP, P = 0.93, 2.0, 0.8


def _expected(zs, zg):  # a value that learned the expected discounted reaching cost
    return expected_reaching_cost(_geodesic(zs, zg), _cross(zs, zg), P, GAMMA, STEP)


def _open(zs, zg):  # an optimistic one: the door-open world's
    return discounted_cost(_geodesic(zs, zg), GAMMA, STEP)


def test_value_quality_without_a_closed_door_keeps_todays_keys():
    today = wall_value_quality(_true_state, _geodesic, num_pairs=300, seed=1)
    zero = dict(door_closed=0.0, gamma=GAMMA, step_length=STEP)
    same = wall_value_quality(_true_state, _geodesic, 300, 1, **zero)
    assert today == same and today["reference"] == VALUE_REFERENCE
    keys = {"spearman", "pearson", "spearman_cross", "pearson_cross", "num_pairs", "reference"}
    assert set(today) == keys
    quality = get_task("wb", noise=0.5).value_quality(_true_state, _geodesic, 300, 1, gamma=GAMMA)
    assert set(quality) == set(today), "noise: the reference stays the noiseless geodesic"


def test_value_quality_against_the_expected_value_of_a_closed_door():
    kwargs = dict(num_pairs=1000, seed=1, door_closed=P, gamma=GAMMA, step_length=STEP)
    expected = wall_value_quality(_true_state, _expected, **kwargs)
    optimistic = wall_value_quality(_true_state, _open, **kwargs)
    assert expected["spearman_expected"] == pytest.approx(1.0, abs=1e-3)
    assert expected["pearson_expected"] == pytest.approx(1.0, abs=1e-3)
    assert expected["spearman"] < 0.97  # measured 0.952: cross-wall pairs cost more
    assert expected["spearman_cross"] == pytest.approx(1.0, abs=1e-3), "the geodesic's order"
    assert optimistic["spearman"] == pytest.approx(1.0, abs=1e-3)
    assert optimistic["spearman_expected"] < 0.97  # measured 0.952
    ratio = expected["cross_ratio_expected"]
    assert ratio > 1.3 and expected["cross_ratio"] == pytest.approx(ratio, rel=0.01)  # 1.438
    assert optimistic["cross_ratio"] == pytest.approx(1.0, abs=0.05)  # measured 1.010
    assert optimistic["cross_ratio_expected"] == ratio
    assert "p 0.8" in expected["reference_expected"]
    assert expected["reference"] == VALUE_REFERENCE
    rare = wall_value_quality(_true_state, _geodesic, **{**kwargs, "door_closed": 1e-6})
    assert rare["spearman_expected"] == pytest.approx(rare["spearman"], abs=1e-4), "p -> 0"
    with pytest.raises(ValueError, match="needs gamma and step_length"):
        wall_value_quality(_true_state, _open, 100, 1, door_closed=P)
    with pytest.raises(ValueError, match=r"door_closed must lie in \[0, 1\], got 1.5"):
        wall_value_quality(_true_state, _open, 100, 1, door_closed=1.5)


def test_the_run_passes_its_gamma_and_the_task_its_step_length():
    task = get_task("wb", door_closed=0.5)
    run = SimpleNamespace(  # what value_quality reads of a run: an approach without a value loss
        task=task,
        eval=SimpleNamespace(value_pairs=200, seed=0),
        train=SimpleNamespace(loss=SimpleNamespace(value=SimpleNamespace(gamma=None))),
    )
    quality = value_quality(run, _true_state, _open)
    assert "gamma 0.98, step 2.0 px" in quality["reference_expected"]  # the paper's VF γ, WB's ℓ
    assert "expected cost: Spearman" in task.value_quality_summary(quality)
    plain = SimpleNamespace(**{**vars(run), "task": get_task("wb")})
    summary = plain.task.value_quality_summary(value_quality(plain, _true_state, _open))
    assert "expected" not in summary
