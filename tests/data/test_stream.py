"""TrajectoryStream: Wall trajectories generated in memory while training, a ring refreshed
chunk by chunk, a pure function of (seed, step); its config keys and a streamed smoke run."""

import sys
from functools import partial
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.data import TrajectoryStream, stream_trajectories
from torchrl_jepa.data.stream import chunk_seed
from torchrl_jepa.experiment.config import ConfigError, DataConfig, load_config
from torchrl_jepa.experiment.identity import differing_keys, result_config
from torchrl_jepa.models import make_encoder
from torchrl_jepa.tasks import get_task

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = str(ROOT / "recipes" / "config")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Chunks are many small ops: one thread (on a busy 2-core box, 2 threads are ~10x slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _stream(seed=0, layout="validation", capacity=8, refresh=4, every=2, length=8):
    task = get_task("wb", layout=layout)
    generate = partial(task.generate, length=length, progress=False)
    return TrajectoryStream(generate, capacity, refresh, every, seed=seed)


def _slot(stream, slot):
    return stream.data[stream.slot_frames(slot)]


def test_chunks_are_a_function_of_seed_and_index():
    a, b, other = _stream(seed=3), _stream(seed=3), _stream(seed=4)
    assert torch.equal(a.data["pixels"], b.data["pixels"])
    assert torch.equal(a.data["action"], b.data["action"])
    assert not torch.equal(a.data["position"], other.data["position"])
    assert chunk_seed(3, 0) != chunk_seed(3, 1) != chunk_seed(4, 1)
    # slot 1 holds chunk 1: the trajectories generate(4, chunk_seed(3, 1)) returns
    data, _ = a.generate(4, chunk_seed(3, 1))
    assert torch.equal(_slot(a, 1)["position"], data["position"])
    assert torch.equal(_slot(a, 1)["episode"], data["episode"] + 4)  # trajectory-major slots


def test_the_ring_replaces_the_oldest_chunk():
    stream = _stream()
    assert stream.advance(0) == [0, 1] and stream.chunk_ids == [0, 1]
    kept = _slot(stream, 1).clone()
    assert stream.advance(1) == [] and stream.advance(2) == [0]  # chunk 2 replaces chunk 0
    assert stream.chunk_ids == [2, 1] and torch.equal(_slot(stream, 1)["pixels"], kept["pixels"])
    assert stream.advance(4) == [1] and stream.chunk_ids == [2, 3]
    data, _ = stream.generate(4, chunk_seed(0, 3))
    assert torch.equal(_slot(stream, 1)["pixels"], data["pixels"])
    assert stream.meta["num_trajectories"] == 8 and stream.meta["crossing_count"] == 4
    get_task("wb", layout="validation").check_meta(stream.meta, "stream")  # the task's meta
    assert stream.trajectories_seen(11) == 8 + 4 * 5 == stream_trajectories(8, 4, 2, 11)
    assert stream_trajectories(8, 4, 0, 11) == 8  # refresh_every=0: never refreshed


def test_a_stream_rebuilt_at_a_step_equals_one_advanced_to_it():
    """What a resumed run rebuilds from its step alone; latents encoded on arrival equal
    latents encoded all at once (of one encoder, or of several under their keys)."""
    torch.manual_seed(0)
    encoder, other = make_encoder("tiny", 2, 0, 8), make_encoder("tiny", 2, 0, 4)
    encoders = {"latent": encoder, "planning_latent": other}
    walked = _stream(length=4)
    latents = walked.encode_latents(encoders, batch_size=16)
    for step in range(7):
        latents.advance(step)
    rebuilt = _stream(length=4)
    rebuilt.advance(6)
    assert walked.chunk_ids == rebuilt.chunk_ids == [4, 3]
    assert torch.equal(walked.data["pixels"], rebuilt.data["pixels"])
    at_once = rebuilt.encode_latents(encoder, batch_size=16)
    assert torch.equal(latents.data["latent"], at_once.data["latent"])
    assert torch.equal(latents.data["episode"], at_once.data["episode"])
    both = rebuilt.encode_latents(encoders, batch_size=16).data
    assert "pixels" not in both.keys() and both["planning_latent"].shape[-1] == 4
    assert torch.equal(latents.data["planning_latent"], both["planning_latent"])
    assert torch.equal(both["latent"], at_once.data["latent"])


@pytest.mark.parametrize("layout", ["random", "validation"])
def test_a_stream_never_yields_an_evaluation_layout(layout):
    task = get_task("wb", layout=layout)
    train, held_out = task.layouts("train"), task.layouts("eval")
    stream = _stream(layout=layout, capacity=32, refresh=16, every=1, length=2)
    seen = []
    for step in range(15):  # 16 chunks, 256 trajectories
        for slot in stream.advance(step):
            seen.append(_slot(stream, slot)["layout"].clone())
    layouts = torch.cat(seen).unique(dim=0)
    assert len(layouts) > 50
    assert (layouts[:, None] == train[None]).all(-1).any(1).all()
    assert not (layouts[:, None] == held_out[None]).all(-1).any(1).any()


def test_windows_never_cross_trajectories_and_follow_the_ring():
    stream = _stream(capacity=8, refresh=4, every=1, length=8)
    rb = stream.replay_buffer(64, slice_len=5, generator=torch.Generator().manual_seed(0))
    goals = stream.trajectory_goals(0.9, generator=torch.Generator().manual_seed(1))
    rb.append_transform(goals)
    for step in range(4):
        stream.advance(step)
        w = rb.sample()
        assert (w["episode"] == w["episode"][:, :1]).all()
        assert (w["step"] == w["step"][:, :1] + torch.arange(5)).all()
        flat = w["episode"] * 9 + w["step"]  # the frames the windows are now
        assert torch.equal(w["pixels"], stream.data["pixels"][flat])
        assert torch.equal(
            w["goal", "pixels"], stream.data["pixels"][w["goal", "episode"] * 9 + w["goal", "step"]]
        )


def test_stream_settings_are_checked():
    with pytest.raises(ValueError, match="source must be one of"):
        DataConfig(source="net")
    with pytest.raises(ValueError, match="stream_capacity must be a positive multiple"):
        DataConfig(source="stream", stream_capacity=150, stream_refresh=100)
    with pytest.raises(ValueError, match="stream_refresh must be >= 2"):
        DataConfig(stream_refresh=1)
    with pytest.raises(ValueError, match="stream_refresh_every must be >= 0"):
        DataConfig(stream_refresh_every=-1)
    with pytest.raises(ValueError, match="refresh"):
        _stream(capacity=6, refresh=4)
    assert DataConfig(source="stream").distinct_trajectories(3001) == 1000 + 100 * 60


def _compose(*overrides):
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="offline_vf_jepa", overrides=list(overrides))


def test_stream_config_keys_name_the_full_key_and_keep_old_run_identities():
    with pytest.raises(ConfigError, match=r"data\.stream_capacity must be a positive multiple"):
        load_config(_compose("data.source=stream", "data.stream_capacity=150"))
    with pytest.raises(ConfigError, match="data.source=stream .* only the Wall tasks"):
        load_config(_compose("task=maze", "data.source=stream"))
    old = {"data": {"root": "d", "seed": 0, "num_trajectories": 1000, "length": 64}}
    disk = {"data": {**old["data"], "source": "disk", "stream_capacity": 1000}}
    stream = {"data": {**old["data"], "source": "stream", "stream_capacity": 1000}}
    assert "data.stream_capacity" not in result_config(disk)  # a disk run does not read it
    assert differing_keys(result_config(old), result_config(disk)) == []
    assert differing_keys(result_config(old), result_config(stream)) == ["data.source"]


def _resume_pair(overrides, stop):
    """Final trainer states: uninterrupted, and interrupted at step ``stop`` then rebuilt
    (models, trainer, stream, sampler) from the checkpointed state, as the recipe resumes."""
    from torchrl_jepa.experiment import make_dataset, make_models, make_sampler, make_trainer

    run = load_config(_compose(*overrides))

    def start(state=None):
        torch.manual_seed(run.seed)
        trainer = make_trainer(run, make_models(run))
        rng = torch.Generator().manual_seed(run.seed)
        if state is not None:
            trainer.load_state_dict(state[0])
            rng.set_state(state[1])
        return trainer, rng, make_sampler(run, trainer, make_dataset(run), rng)

    trainer, rng, sample = start()
    while not trainer.done:
        trainer.train_step(sample())
    reference = trainer.state_dict()
    trainer, rng, sample = start()
    for _ in range(stop):
        trainer.train_step(sample())
    trainer, _, sample = start((trainer.state_dict(), rng.get_state()))
    while not trainer.done:
        trainer.train_step(sample())
    return reference, trainer.state_dict(), sample


def test_a_streamed_sep_run_resumes_bit_exactly(capsys):
    """VF (Sep): 2 encoder steps on frames, then 2 predictor steps on latents re-encoded as
    chunks arrive (a refresh every step); interrupted in the predictor phase."""
    overrides = [
        "task=wb", "task.layout=validation", "approach=VF", "scale=smoke",
        "data.source=stream", "data.stream_capacity=8", "data.stream_refresh=4",
        "data.stream_refresh_every=1", "data.length=16", "train.slice_len=9", "train.steps=2",
    ]  # fmt: skip
    reference, resumed, sampler = _resume_pair(overrides, stop=3)
    assert "streaming 20 distinct trajectories over 4 steps" in capsys.readouterr().out
    for key in ("encoder", "predictor"):
        for name, value in reference[key].items():
            assert torch.equal(value, resumed[key][name]), f"{key}.{name}"
    assert reference["history"] == resumed["history"]
    assert sampler.dataset.chunk_ids == [4, 3]  # last step 3: chunks 3 and 4, 4 in slot 0


def test_a_streamed_two_level_run_resumes_bit_exactly_in_its_map_phase(capsys):
    """two_level on a stream (a refresh every step): 2 joint steps, 1 predictor step and 3 map
    steps on latents (E_1's; then E_1's and E_2's) re-encoded as chunks arrive; interrupted in
    the map phase."""
    overrides = [
        "task=wb", "task.layout=validation", "approach=two_level", "scale=smoke",
        "data.source=stream", "data.stream_capacity=8", "data.stream_refresh=4",
        "data.stream_refresh_every=1", "data.length=16", "train.slice_len=9", "train.steps=2",
        "train.predictor_steps=3",
    ]  # fmt: skip
    reference, resumed, sampler = _resume_pair(overrides, stop=6)
    assert "streaming 36 distinct trajectories over 8 steps" in capsys.readouterr().out
    assert reference["phase_steps"] == [2, 1, 2, 3]
    for key in ("encoder", "predictor", "planning_encoder", "latent_map"):
        for name, value in reference[key].items():
            assert torch.equal(value, resumed[key][name]), f"{key}.{name}"
    assert reference["history"] == resumed["history"]
    assert all("loss_map" in m for m in reference["history"][5:])
    assert sampler.dataset.chunk_ids == sampler._encoded.chunk_ids == [8, 7]
    latents = sampler._encoded.data
    assert {"latent", "planning_latent"} <= latents.keys() and "pixels" not in latents.keys()


def test_the_smoke_recipe_runs_on_a_stream(tmp_path):
    sys.path.insert(0, str(ROOT / "recipes"))
    import offline_vf_jepa

    metrics = offline_vf_jepa.train_and_evaluate(
        _compose(
            "task=wb",
            "task.layout=validation",
            "approach=VF_pred",
            "scale=smoke",
            "logger=none",
            f"run_dir={tmp_path / 'run'}",
            f"data.root={tmp_path / 'none'}",
            "data.source=stream",
            "data.stream_capacity=8",
            "data.stream_refresh=4",
            "data.stream_refresh_every=2",
            "eval.plots=false",
        )
    )
    assert not (tmp_path / "none").exists()  # no dataset on disk
    budget = metrics["budget"]
    assert budget["data_source"] == "stream" and budget["distinct_trajectories"] == 8 + 4
    assert metrics["latent_probe"]["num_frames"] > 0 and metrics["value_quality"]
    import probe_latents  # a tool regenerates the stream as it stood at the last step

    assert probe_latents.probe_run(tmp_path / "run") == pytest.approx(metrics["latent_probe"])
