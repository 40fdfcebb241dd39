"""The ``device`` setting end to end: resolution and its errors, and an audit of every tensor
that a training step, an encoding, a plan and a rollout touch (each must live on the configured
device). The audit runs on the CPU everywhere and on CUDA where a GPU is visible (``gpu``
marker: skipped without one)."""

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves

from torchrl_jepa.approaches import APPROACHES, get_approach
from torchrl_jepa.device import autocast, resolve_device, to_device
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.experiment.build import make_encode
from torchrl_jepa.models import IQE, EuclideanDistance, Predictor, StateEncoder
from torchrl_jepa.planners.mppi import MPPIPlanner
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer

CUDA = torch.cuda.is_available()
DEVICES = [
    "cpu",
    pytest.param(
        "cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(not CUDA, reason="no CUDA device")]
    ),
]
TRANSFERS = {"aten._to_copy.default", "aten.copy_.default", "aten._pin_memory.default"}


class DeviceAudit(TorchDispatchMode):
    """Records the device of every tensor argument and output of every aten op (0-dim CPU
    tensors are scalars, valid on any device; host-to-device copies are the transfers)."""

    def __init__(self):
        super().__init__()
        self.seen: dict[str, set[str]] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if str(func) not in TRANSFERS and not str(func).startswith("aten.is_pinned"):
            for t in tree_leaves((args, kwargs, out)):
                if isinstance(t, torch.Tensor) and not (t.device.type == "cpu" and t.ndim == 0):
                    self.seen.setdefault(str(t.device.type), set()).add(str(func))
        return out

    def elsewhere(self, device: str) -> dict[str, set[str]]:
        return {d: ops for d, ops in self.seen.items() if d != device}


def test_the_audit_sees_a_tensor_on_another_device():
    with DeviceAudit() as audit:
        torch.ones(3, device="meta") * 2
        torch.ones(3) + torch.tensor(1.0)  # a 0-dim CPU scalar counts as on any device
    assert audit.elsewhere("cpu") == {"meta": {"aten.ones.default", "aten.mul.Tensor"}}
    assert audit.elsewhere("meta") == {"cpu": {"aten.ones.default", "aten.add.Tensor"}}


def _models(device, latent_dim=32):
    torch.manual_seed(0)
    encoder = StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=latent_dim)
    predictor = Predictor(latent_dim=latent_dim, hidden_dims=(32,))
    distance = IQE(num_components=latent_dim // 8, dim_per_component=8)
    return encoder.to(device), predictor.to(device), distance.to(device)


# ---- resolving the setting


def test_auto_is_cuda_when_available_else_cpu(monkeypatch):
    assert resolve_device("auto") == torch.device("cuda" if CUDA else "cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(ValueError, match=r"'cuda:3' was asked for, but only 1 GPU\(s\)"):
        resolve_device("cuda:3")


def test_the_cpu_isa_is_the_widest_unit_its_flags_name(monkeypatch):
    import torchrl_jepa.device as device_module

    for flags, isa in (
        ("fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile", "AMX"),
        ("fpu avx2 avx512f avx512_bf16", "AVX-512 BF16"),
        ("fpu avx2 avx512f", "AVX-512"),
        ("fpu sse4_2 avx2", "AVX2"),
        ("", "other"),  # /proc/cpuinfo unreadable
    ):
        monkeypatch.setattr(device_module, "cpu_flags", lambda flags=flags: set(flags.split()))
        assert device_module.cpu_isa() == isa
        assert device_module.machine_record(torch.device("cpu"))["isa"] == isa


def test_bad_devices_are_refused_with_the_remedy(monkeypatch):
    assert resolve_device("cpu") == resolve_device(torch.device("cpu")) == torch.device("cpu")
    for bad in ("quantum", "tpu", "mps", 3):
        with pytest.raises(ValueError, match="device must be auto .*, cpu, cuda or cuda:N"):
            resolve_device(bad)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match="CUDA is not available .*pass device=cpu or device=auto"):
        resolve_device("cuda")


def test_the_recipe_validates_the_device_before_any_work():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "recipes"))
    from test_config_groups import _compose

    from torchrl_jepa.experiment import load_config

    assert load_config(_compose("scale=smoke", "device=cpu")).device == torch.device("cpu")
    with pytest.raises(ValueError, match="^device must be"):
        load_config(_compose("scale=smoke", "device=quantum"))


def test_to_device_leaves_a_batch_on_its_device_alone():
    td = TensorDict({"x": torch.zeros(3, 2)}, [3], device="cpu")
    assert to_device(td, torch.device("cpu")) is td
    moved = to_device(TensorDict({"x": torch.zeros(3, 2)}, [3]), torch.device("cpu"))
    assert moved.device == torch.device("cpu")
    with autocast("cpu", bf16=True):
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16


def test_the_trainer_refuses_modules_on_other_devices():
    encoder, predictor, distance = _models("cpu")
    with pytest.raises(ValueError, match="predictor must be on the encoder's device cpu"):
        WorldModelTrainer("VF_quasi", encoder, predictor.to("meta"), distance, TrainConfig(steps=1))


# ---- the audit: every tensor a step touches is on the configured device


PLDM_TERMS = {"vcreg": {"std_t_coeff": 0.25, "sim_t_coeff": 0.75}, "idm": {"coeff": 1.0}}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize(
    ("approach", "extra"),
    [(name, {}) for name in APPROACHES]
    + [
        ("pred_VCReg", PLDM_TERMS),
        ("VF_quasi", {"value": {"goals": "trajectory", "target_tau": 0.5}}),
    ],
    ids=[*APPROACHES, "pred_VCReg+pldm_terms", "VF_quasi+trajectory_goals+ema"],
)
def test_a_training_step_computes_only_on_the_device(device, approach, extra, tiny_ws):
    encoder, predictor, distance = _models(device)
    if get_approach(approach).value_distance == "euclidean":
        distance = EuclideanDistance()
    value = {"num_random_goals": 2, **extra.get("value", {})}
    config = TrainConfig(steps=2, predictor_steps=2, batch_size=4, loss={**extra, "value": value})
    trainer = WorldModelTrainer(approach, encoder, predictor, distance, config)
    sampler = WindowSampler(trainer, tiny_ws, 4, generator=torch.Generator().manual_seed(0))
    while not trainer.done:  # both phases of Sep approaches (the second on cached latents)
        batch = sampler()  # sampled on the CPU, from the memory-mapped dataset
        with DeviceAudit() as audit:
            trainer.train_step(batch)
        assert audit.seen and not audit.elsewhere(device), audit.elsewhere(device)
    params = [p for m in (encoder, predictor, distance) for p in m.parameters()]
    assert {p.device.type for p in params} == {device}
    for phase in trainer.phases:  # target parameters
        for buffer in phase.losses.buffers():
            assert buffer.device.type == device


def _host_reads_by_the_package(monkeypatch) -> list[str]:
    """Records each ``.item()`` / ``.tolist()`` called from torchrl_jepa's code (a device-to-host
    copy, i.e. a sync, on CUDA); torch's own (Adam's CPU step counters) are not ours."""
    package = str(Path(__file__).resolve().parents[1] / "torchrl_jepa")
    calls: list[str] = []
    for method in ("item", "tolist"):
        original = getattr(torch.Tensor, method)

        def wrapper(self, *args, _original=original, _method=method, **kwargs):
            caller = sys._getframe(1).f_code
            if caller.co_filename.startswith(package):
                calls.append(f"{Path(caller.co_filename).name}:{caller.co_name}:{_method}")
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, method, wrapper)
    return calls


@pytest.mark.parametrize("approach", ["VF_quasi", "pred_VCReg", "VF_quasi_pred"])
def test_a_training_step_reads_the_device_twice_at_most(approach, tiny_ws, monkeypatch):
    """One read of every loss and metric, one of the gradient norm: each ``.item()`` is a sync
    that stalls a GPU, and a step used to make one per metric (9 in VF_quasi)."""
    encoder, predictor, distance = _models("cpu")
    if get_approach(approach).value_distance == "euclidean":
        distance = EuclideanDistance()
    config = TrainConfig(
        steps=1, predictor_steps=1, batch_size=4, loss={"value": {"num_random_goals": 2}}
    )
    trainer = WorldModelTrainer(approach, encoder, predictor, distance, config)
    sampler = WindowSampler(trainer, tiny_ws, 4, generator=torch.Generator().manual_seed(0))
    while not trainer.done:
        batch = sampler()
        calls = _host_reads_by_the_package(monkeypatch)
        metrics = trainer.train_step(batch)
        monkeypatch.undo()
        assert len(calls) <= 2, calls
        assert sorted(calls) == sorted(
            ["trainer.py:train_step:tolist"]
            + (["trainer.py:train_step:item"] if "grad_norm" in metrics else [])
        )
        assert all(
            isinstance(v, float) for k, v in metrics.items() if k not in ("step", "phase_step")
        )


@pytest.mark.gpu
@pytest.mark.skipif(not CUDA, reason="no CUDA device")
def test_a_cuda_training_step_syncs_twice_at_most(tiny_ws):
    """CUDA's own count: ``set_sync_debug_mode`` warns at every synchronising call."""
    import warnings

    encoder, predictor, distance = _models("cuda")
    config = TrainConfig(steps=3, batch_size=4, loss={"value": {"num_random_goals": 2}})
    trainer = WorldModelTrainer("VF_quasi", encoder, predictor, distance, config)
    sampler = WindowSampler(trainer, tiny_ws, 4, generator=torch.Generator().manual_seed(0))
    trainer.train_step(sampler())  # warm-up: lazy initialisations may sync
    batch = sampler()
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("warn")
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            trainer.train_step(batch)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    syncs = [str(w.message) for w in seen if "synchroniz" in str(w.message).lower()]
    assert len(syncs) <= 2, syncs


@pytest.mark.parametrize("device", DEVICES)
def test_encoding_planning_and_rollouts_compute_only_on_the_device(device):
    encoder, predictor, distance = _models(device)
    encode = make_encode(encoder, bf16=False)
    env = LatentGoalEnv(predictor, distance, latent_dim=32, action_bound=2.0, device=device)
    planner = MPPIPlanner(env, num_samples=16, horizon=4, iterations=2, seed=0)
    frames = torch.randint(0, 256, (3, 2, 64, 64), dtype=torch.uint8)  # from a CPU simulator
    with DeviceAudit() as audit:
        z, z_goal = encode(frames), encode(frames.flip(0))
        plan = planner.plan(z, z_goal, horizon=4)
        td = env.reset(TensorDict({"latent": z, "goal_latent": z_goal}, [3], device=device))
        env.rollout(3, policy=planner, tensordict=td, auto_reset=False)
    assert z.device.type == plan.device.type == device
    assert audit.seen and not audit.elsewhere(device), audit.elsewhere(device)


@pytest.mark.parametrize("device", DEVICES)
def test_the_wall_simulator_and_the_mpc_loop_compute_only_on_the_device(device):
    from tqdm.auto import tqdm

    from torchrl_jepa.planners.mpc import _run_episodes, evaluate
    from torchrl_jepa.tasks import get_task

    task = get_task("wb")
    encoder, predictor, distance = _models(device)
    encode = make_encode(encoder, bf16=False)
    env_model = LatentGoalEnv(predictor, distance, latent_dim=32, action_bound=3.6, device=device)

    def planner():  # a fresh generator: the same plans
        return MPPIPlanner(env_model, num_samples=16, horizon=4, iterations=1, seed=0)

    problems = task.evaluation_problems(3, seed=0)  # drawn on the CPU, once
    env = task.make_env(problems, 4, device=device)
    goal = problems.goal.to(device)
    with DeviceAudit() as audit:
        td = task.reset(env, problems)
        part = _run_episodes(task, env, td, goal, encode, planner(), 4, 2, tqdm(disable=True))
    assert td["pixels"].device.type == part["positions"].device.type == device
    assert audit.seen and not audit.elsewhere(device), audit.elsewhere(device)
    result = evaluate(task, encode, planner(), 3, 0, 2, 4, progress=False, device=device)
    assert result.positions.device.type == "cpu" and result.positions.shape == (3, 5, 2)
    assert torch.equal(result.positions, part["positions"].cpu())


@pytest.mark.parametrize("device", DEVICES)
def test_checkpoints_load_across_devices(device, tmp_path, tiny_ws):
    """Trained on ``device``, saved, loaded onto the CPU with ``map_location`` (as RunDir
    does): same weights, same next step."""
    trained = WorldModelTrainer("VF_quasi", *_models(device), TrainConfig(steps=3, batch_size=4))
    sampler = WindowSampler(trained, tiny_ws, 4, generator=torch.Generator().manual_seed(0))
    trained.train_step(sampler())
    torch.save(trained.state_dict(), tmp_path / "last.pt")
    state = torch.load(tmp_path / "last.pt", weights_only=False, map_location="cpu")
    loaded = WorldModelTrainer("VF_quasi", *_models("cpu"), TrainConfig(steps=3, batch_size=4))
    loaded.load_state_dict(state)
    for a, b in zip(trained.encoder.parameters(), loaded.encoder.parameters(), strict=True):
        assert b.device.type == "cpu" and torch.allclose(a.cpu(), b)
    assert loaded.global_step == 1
    loaded.train_step(sampler())  # the optimiser state moved along
    assert all(
        s.device.type == "cpu"
        for group in loaded.optimizer.state.values()
        for s in group.values()
        if isinstance(s, torch.Tensor) and s.ndim > 0
    )


@pytest.mark.gpu
@pytest.mark.skipif(not CUDA, reason="no CUDA device")
def test_the_recipe_runs_on_cuda_and_its_run_evaluates_on_the_cpu(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "recipes"))
    from test_offline_vf_jepa import _run_in_process

    base = ["scale=smoke", "logger=none", f"run_dir={tmp_path / 'run'}", f"data.root={tmp_path}"]
    base += ["train.bf16=false", "planner.bf16=false"]  # auto could differ between the devices
    on_gpu = _run_in_process([*base, "device=cuda"])
    assert on_gpu["mpc"]["episodes"] == 2
    again = _run_in_process([*base, "device=cpu", "force=true"])  # resumes the GPU checkpoint
    assert again["budget"]["train_steps"] == on_gpu["budget"]["train_steps"]


def test_bf16_auto_follows_what_is_fast_on_the_device(monkeypatch):
    import torchrl_jepa.device as device_module
    from torchrl_jepa.device import resolve_bf16

    cpu = torch.device("cpu")
    assert resolve_bf16(True, cpu) is True and resolve_bf16(False, cpu) is False
    monkeypatch.setattr(device_module, "cpu_flags", lambda: {"avx2", "fma"})
    assert resolve_bf16("auto", cpu) is False  # emulated: 6-8x slower than fp32
    monkeypatch.setattr(device_module, "cpu_flags", lambda: {"avx2", "amx_bf16"})
    assert resolve_bf16("auto", cpu) is True
    monkeypatch.setattr(device_module, "cpu_flags", lambda: {"avx512f", "avx512_bf16"})
    assert resolve_bf16("auto", cpu) is True
    with pytest.raises(ValueError, match="bf16 must be true, false or auto, got 'fast'"):
        resolve_bf16("fast", cpu)


def test_the_recipe_resolves_bf16_auto_and_names_a_bad_value():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "recipes"))
    from test_config_groups import _compose

    from torchrl_jepa.device import bf16_is_fast
    from torchrl_jepa.experiment import load_config

    run = load_config(_compose("scale=smoke"))
    assert run.train.bf16 is run.planner.bf16 is bf16_is_fast(run.device)
    assert load_config(_compose("scale=smoke", "train.bf16=true")).train.bf16 is True
    for key in ("train.bf16", "planner.bf16"):
        with pytest.raises(ValueError, match=rf"^{key} must be true, false or auto"):
            load_config(_compose("scale=smoke", f"{key}=fast"))
