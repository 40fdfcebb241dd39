"""The approaches table and the training loop."""

import copy

import pytest
import torch

from torchrl_jepa.approaches import APPROACHES, get_approach
from torchrl_jepa.models import IQE, EuclideanDistance, Predictor, StateEncoder
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer, lr_factor

PAPER_NAMES = [
    "Contrastive",
    "Regressive",
    "pred_VCReg",
    "pred_EMA",
    "VF",
    "VF_pred",
    "VF_quasi",
    "VF_quasi_pred",
    "VF_VCReg",
    "VF_VCReg_pred",
]


def _models(approach, latent_dim=64):
    torch.manual_seed(0)
    encoder = StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=latent_dim)
    predictor = Predictor(latent_dim=latent_dim, hidden_dims=(64,))
    a = get_approach(approach)
    distance = (
        IQE(num_components=latent_dim // 8, dim_per_component=8)
        if a.value_distance == "iqe"
        else EuclideanDistance()
    )
    return encoder, predictor, distance


def test_table_has_the_papers_ten_approaches():
    assert list(APPROACHES) == PAPER_NAMES
    sep = {n for n, a in APPROACHES.items() if a.sep}
    assert sep == {"Contrastive", "Regressive", "VF", "VF_quasi", "VF_VCReg"}
    assert (
        APPROACHES["VF_quasi"].value_distance == "iqe"
        and APPROACHES["VF_quasi_pred"].planning_distance == "iqe"
    )
    assert APPROACHES["pred_EMA"].prediction_target == "ema"
    assert APPROACHES["Regressive"].encoder_losses == ("regressive", "vcreg")
    with pytest.raises(
        ValueError, match="unknown approach 'VFquasi'; valid approaches: Contrastive, Regressive"
    ):
        get_approach("VFquasi")


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_every_approach_runs_two_steps_per_phase_on_tiny_wall_data(name, tiny_ws):
    encoder, predictor, distance = _models(name)
    trainer = WorldModelTrainer(
        name,
        encoder,
        predictor,
        distance,
        TrainConfig(steps=2, bf16=True, optim={"warmup_steps": 1}),
    )
    rb = tiny_ws.replay_buffer(
        batch_size=4, slice_len=9, generator=torch.Generator().manual_seed(0)
    )
    before_enc = copy.deepcopy(encoder.state_dict())
    before_pred = copy.deepcopy(predictor.state_dict())
    history = trainer.fit(rb.sample, progress=False)
    a = get_approach(name)
    assert len(history) == (4 if a.sep else 2) and trainer.done
    assert all(torch.isfinite(torch.tensor(m["loss"])) for m in history)
    losses = {k for m in history for k in m if k.startswith("loss_")}
    expected = {"loss_pred"}
    expected |= {"loss_value"} if a.uses_value else set()
    expected |= {"loss_vcreg_std", "loss_vcreg_cov"} if "vcreg" in a.encoder_losses else set()
    expected |= {"loss_contrastive"} if "contrastive" in a.encoder_losses else set()
    expected |= {"loss_regressive"} if "regressive" in a.encoder_losses else set()
    assert losses == expected
    changed = lambda before, module: any(  # noqa: E731
        not torch.equal(before[k], v)
        for k, v in module.state_dict().items()
        if v.is_floating_point()
    )
    assert changed(before_enc, encoder) and changed(before_pred, predictor)


def test_sep_phase_two_freezes_the_encoder(tiny_ws):
    encoder, predictor, distance = _models("VF")
    trainer = WorldModelTrainer(
        "VF", encoder, predictor, distance, TrainConfig(steps=2, optim={"warmup_steps": 0})
    )
    rb = tiny_ws.replay_buffer(
        batch_size=4, slice_len=5, generator=torch.Generator().manual_seed(0)
    )
    predictor_before = copy.deepcopy(predictor.state_dict())
    for _ in range(2):  # phase 1: encoder only
        trainer.train_step(rb.sample())
    assert all(torch.equal(predictor_before[k], v) for k, v in predictor.state_dict().items())
    assert trainer.phase.name == "predictor"
    encoder_after_phase1 = copy.deepcopy(encoder.state_dict())
    for _ in range(2):
        trainer.train_step(rb.sample())
    assert all(torch.equal(encoder_after_phase1[k], v) for k, v in encoder.state_dict().items()), (
        "phase 2 must change neither encoder weights nor BatchNorm statistics"
    )
    assert not all(torch.equal(predictor_before[k], v) for k, v in predictor.state_dict().items())


@pytest.mark.parametrize("name", PAPER_NAMES)
def test_every_approach_gets_the_same_encoder_and_predictor_updates(name):
    """Table 2's budget: E encoder updates and P predictor updates for every approach (Sep: E
    encoder steps then P predictor steps; joint: E joint steps then P - E predictor steps)."""
    trainer = WorldModelTrainer(name, *_models(name), TrainConfig(steps=3, predictor_steps=7))
    assert trainer.updates == {"encoder": 3, "predictor": 7}
    assert trainer.total_steps == (10 if get_approach(name).sep else 7)
    # P = E (the default): joint approaches run their joint phase only, as before
    trainer = WorldModelTrainer(name, *_models(name), TrainConfig(steps=3))
    assert trainer.updates == {"encoder": 3, "predictor": 3}
    assert [p.name for p in trainer.phases] == (
        ["encoder", "predictor"] if get_approach(name).sep else ["joint"]
    )


def test_value_hyperparameters_per_distance_then_overrides():
    def resolved(config, distance):
        v = config.loss.value.resolved(distance)
        return {"gamma": v.gamma, "expectile": v.expectile}

    paper = TrainConfig()
    assert resolved(paper, "euclidean") == {"gamma": 0.98, "expectile": 0.8}
    assert resolved(paper, "iqe") == {"gamma": 0.93, "expectile": 0.6}
    assert resolved(paper, None) == {"gamma": None, "expectile": None}
    chosen = TrainConfig(loss={"value": {"per_distance": {"iqe": {"gamma": 0.98}}}})
    assert resolved(chosen, "iqe") == {"gamma": 0.98, "expectile": 0.6}
    assert resolved(chosen, "euclidean") == {"gamma": 0.98, "expectile": 0.8}
    both = TrainConfig(
        loss={"value": {"per_distance": {"iqe": {"gamma": 0.98}}, "gamma": 0.9, "expectile": 0.7}}
    )
    assert resolved(both, "iqe") == {"gamma": 0.9, "expectile": 0.7}
    trainer = WorldModelTrainer("VF_quasi", *_models("VF_quasi"), chosen)
    assert trainer.value_gamma == 0.98 and trainer.config.loss.value.per_distance is None
    assert trainer.phases[0].losses["value"].gamma == 0.98
    for bad, message in (
        ({"l2": {"gamma": 0.9}}, "loss.value.per_distance must map distances among"),
        ({"iqe": {"gama": 0.9}}, "per_distance.iqe.gama is no setting"),
        ({"iqe": {"gamma": 1.0}}, r"per_distance.iqe.gamma must lie in \(0, 1\)"),
        ({"iqe": {"gamma": "high"}}, "per_distance.iqe.gamma must be a number"),
    ):
        with pytest.raises(ValueError, match=message):
            TrainConfig(loss={"value": {"per_distance": bad}})


def test_a_joint_approach_cannot_have_fewer_predictor_than_joint_steps():
    with pytest.raises(ValueError, match=r"predictor_steps \(2\) must be >= train.steps \(3\)"):
        WorldModelTrainer(
            "pred_VCReg", *_models("pred_VCReg"), TrainConfig(steps=3, predictor_steps=2)
        )


def test_joint_then_predictor_phase_freezes_the_encoder_and_trains_the_predictor(tiny_ws):
    encoder, predictor, distance = _models("pred_VCReg")
    cfg = TrainConfig(steps=2, predictor_steps=5, optim={"warmup_steps": 0})
    trainer = WorldModelTrainer("pred_VCReg", encoder, predictor, distance, cfg)
    assert [(p.name, p.steps) for p in trainer.phases] == [("joint", 2), ("predictor", 3)]
    sampler = WindowSampler(trainer, tiny_ws, batch_size=4, slice_len=9, progress=False,
                            generator=torch.Generator().manual_seed(0))  # fmt: skip
    for _ in range(2):
        trainer.train_step(sampler())
    assert trainer.phase.name == "predictor" and trainer.phase.latent_inputs
    encoder_after_joint = copy.deepcopy(encoder.state_dict())
    predictor_after_joint = copy.deepcopy(predictor.state_dict())
    batch = sampler()
    assert "latent" in batch.keys()  # windows of the frozen encoder's cached latents
    losses = [trainer.train_step(batch)["loss"]]
    losses += [trainer.train_step(sampler())["loss"] for _ in range(2)]
    assert trainer.done and all(torch.isfinite(torch.tensor(losses)))
    assert all(torch.equal(encoder_after_joint[k], v) for k, v in encoder.state_dict().items()), (
        "the predictor-only phase must change neither encoder weights nor BatchNorm statistics"
    )
    assert not all(
        torch.equal(predictor_after_joint[k], v) for k, v in predictor.state_dict().items()
    ), "the predictor must keep learning after the joint phase"


def test_encode_latents_encodes_every_frame_in_eval_mode(tiny_ws):
    encoder, _, _ = _models("VF")
    encoder.train()
    encoded = tiny_ws.encode_latents(encoder, batch_size=7)
    assert encoder.training  # the mode is restored
    assert (
        "pixels" not in encoded.data.keys() and encoded.num_trajectories == tiny_ws.num_trajectories
    )
    encoder.eval()
    with torch.no_grad():
        expected = encoder(tiny_ws.data["pixels"][:20])
    torch.testing.assert_close(encoded.data["latent"][:20], expected)
    assert torch.equal(encoded.data["action"], tiny_ws.data["action"].contiguous())
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        tiny_ws.encode_latents(encoder, batch_size=0)
    # several encoders, each under its key, in one pass over the frames
    other = StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=16).train()
    both = tiny_ws.encode_latents({"latent": encoder, "planning_latent": other}, batch_size=7)
    assert other.training and both.data["planning_latent"].shape == (len(tiny_ws.data), 16)
    assert torch.equal(both.data["latent"], encoded.data["latent"])
    other.eval()
    with torch.no_grad():
        torch.testing.assert_close(
            both.data["planning_latent"][:20], other(tiny_ws.data["pixels"][:20])
        )
    with pytest.raises(ValueError, match=r"latent keys \['action'\] are keys of the data"):
        tiny_ws.encode_latents({"action": encoder})


def test_sep_predictor_phase_on_cached_latents_matches_frames(tiny_ws):
    """The WindowSampler's encode-once latents train the Sep predictor like frames do."""

    def run(use_sampler):
        encoder, predictor, distance = _models("VF")
        cfg = TrainConfig(steps=3, optim={"warmup_steps": 1})
        trainer = WorldModelTrainer("VF", encoder, predictor, distance, cfg)
        gen = torch.Generator().manual_seed(0)
        if use_sampler:
            sample = WindowSampler(trainer, tiny_ws, 4, 5, generator=gen, progress=False)
        else:
            sample = tiny_ws.replay_buffer(batch_size=4, slice_len=5, generator=gen).sample
        torch.manual_seed(1)
        batches = []
        while not trainer.done:
            batch = sample()
            batches.append("latent" in batch.keys())
            trainer.train_step(batch)
        return batches, trainer.history, predictor.state_dict()

    kinds_a, hist_a, pred_a = run(False)
    kinds_b, hist_b, pred_b = run(True)
    assert kinds_a == [False] * 6 and kinds_b == [False] * 3 + [True] * 3
    for a, b in zip(hist_a, hist_b, strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5)
    for key, value in pred_a.items():
        torch.testing.assert_close(pred_b[key], value, rtol=1e-4, atol=1e-6)


def test_latent_batches_are_refused_where_the_encoder_trains(tiny_ws):
    encoder, predictor, distance = _models("VF")
    trainer = WorldModelTrainer("VF", encoder, predictor, distance, TrainConfig(steps=2))
    batch = tiny_ws.encode_latents(encoder).replay_buffer(4, 5).sample()
    with pytest.raises(ValueError, match="phase 'encoder' trains from frames"):
        trainer.train_step(batch)


def test_target_parameters_follow_online_ones_by_soft_update(tiny_ws):
    encoder, predictor, distance = _models("pred_EMA")
    trainer = WorldModelTrainer(
        "pred_EMA",
        encoder,
        predictor,
        distance,
        TrainConfig(steps=3, loss={"prediction": {"target_tau": 0.5}}),
    )
    loss = trainer.phase.losses["pred"]
    target0 = loss.target_encoder_params.clone()
    rb = tiny_ws.replay_buffer(
        batch_size=4, slice_len=5, generator=torch.Generator().manual_seed(0)
    )
    trainer.train_step(rb.sample())
    online = loss.encoder_params
    moved = (
        (loss.target_encoder_params["stem", "0", "weight"] - target0["stem", "0", "weight"])
        .abs()
        .sum()
    )
    assert moved > 0
    gap = (
        (loss.target_encoder_params["stem", "0", "weight"] - online["stem", "0", "weight"])
        .abs()
        .sum()
    )
    assert gap < (target0["stem", "0", "weight"] - online["stem", "0", "weight"]).abs().sum()


def test_nan_loss_stops_training_with_the_term_named(tiny_ws):
    encoder, predictor, distance = _models("VF")
    trainer = WorldModelTrainer("VF", encoder, predictor, distance, TrainConfig(steps=2))
    batch = tiny_ws.replay_buffer(batch_size=4, slice_len=5).sample()
    with torch.no_grad():
        encoder.head.weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="loss_value of the value loss is nan at step 0"):
        trainer.train_step(batch)


def test_resume_from_state_dict_is_exact(tiny_ws):
    def run(split):
        encoder, predictor, distance = _models("VF_quasi_pred")
        cfg = TrainConfig(steps=4, optim={"warmup_steps": 1})
        trainer = WorldModelTrainer("VF_quasi_pred", encoder, predictor, distance, cfg)
        gen = torch.Generator().manual_seed(0)
        rb = tiny_ws.replay_buffer(batch_size=4, slice_len=5, generator=gen)
        torch.manual_seed(123)
        for _ in range(split):
            trainer.train_step(rb.sample())
        if split < 4:  # "interrupt": rebuild everything from the checkpoint
            state = copy.deepcopy(trainer.state_dict())
            gen_state = gen.get_state()
            encoder, predictor, distance = _models("VF_quasi_pred")
            trainer = WorldModelTrainer("VF_quasi_pred", encoder, predictor, distance, cfg)
            trainer.load_state_dict(state)
            gen = torch.Generator()
            gen.set_state(gen_state)
            rb = tiny_ws.replay_buffer(batch_size=4, slice_len=5, generator=gen)
            while not trainer.done:
                trainer.train_step(rb.sample())
        return trainer.history, encoder.state_dict()

    hist_a, enc_a = run(4)
    hist_b, enc_b = run(2)
    assert [m["loss"] for m in hist_a] == [m["loss"] for m in hist_b]
    assert all(torch.equal(enc_a[k], enc_b[k]) for k in enc_a)


@pytest.mark.slow
def test_compiled_encoder_trains_like_the_eager_one(tiny_ws):
    """train.compile: the same module and parameters through torch.compile, same losses."""

    def run(compile_):
        encoder, predictor, distance = _models("VF_pred")
        cfg = TrainConfig(steps=3, compile=compile_, optim={"warmup_steps": 1})
        trainer = WorldModelTrainer("VF_pred", encoder, predictor, distance, cfg)
        rb = tiny_ws.replay_buffer(
            batch_size=4, slice_len=5, generator=torch.Generator().manual_seed(0)
        )
        torch.manual_seed(1)
        history = trainer.fit(rb.sample, progress=False)
        return trainer, [m["loss"] for m in history], encoder.state_dict()

    _, eager, enc_eager = run(False)
    trainer, compiled, enc_compiled = run(True)
    assert len(trainer._compiled) == 1  # one compiled encoder, shared parameters
    # the same first step; later ones drift apart by float reassociation only (Adam amplifies it)
    assert compiled[0] == pytest.approx(eager[0], rel=1e-4)
    assert compiled == pytest.approx(eager, rel=2e-2)
    # Adam moves each weight by ~lr per step whatever the gradient's size, so a near-zero
    # gradient can flip a weight's step; on average the weights agree far below that
    gaps = torch.cat(
        [
            (enc_compiled[k] - v).abs().flatten()
            for k, v in enc_eager.items()
            if v.is_floating_point()
        ]
    )
    assert gaps.mean() < 0.05 * 0.0028


def test_lr_schedule_warmup_then_cosine():
    assert lr_factor(0, 100, 10) == pytest.approx(0.1)
    assert lr_factor(9, 100, 10) == pytest.approx(1.0)
    assert lr_factor(10, 100, 10) == pytest.approx(1.0)
    assert lr_factor(55, 100, 10) == pytest.approx(0.5)
    assert lr_factor(100, 100, 10) == pytest.approx(0.0, abs=1e-9)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="steps must be >= 0, got -1"):
        TrainConfig(steps=-1)
    with pytest.raises(ValueError, match=r"expectile must lie in \(0, 1\), got 1.5"):
        TrainConfig(loss={"value": {"expectile": 1.5}})
    encoder, predictor, _ = _models("VF")
    with pytest.raises(ValueError, match="needs a value distance"):
        WorldModelTrainer("VF", encoder, predictor, None)


# ----------------------------------------------------------------------------- two levels
def _two_level_models(latent_dim=32):
    torch.manual_seed(0)
    make = lambda: StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=latent_dim)  # noqa: E731
    latent_map = torch.nn.Sequential(
        torch.nn.Linear(latent_dim, 64), torch.nn.GELU(), torch.nn.Linear(64, latent_dim)
    )
    return make(), Predictor(latent_dim=latent_dim, hidden_dims=(64,)), make(), latent_map


def _two_level_trainer(steps, predictor_steps=None, latent_dim=32, **optim):
    e1, predictor, e2, h = _two_level_models(latent_dim)
    cfg = TrainConfig(steps=steps, predictor_steps=predictor_steps, optim=optim)
    trainer = WorldModelTrainer("two_level", e1, predictor, EuclideanDistance(), cfg,
                                planning_encoder=e2, latent_map=h)  # fmt: skip
    return trainer, (e1, predictor, e2, h)


def test_two_level_runs_pred_VCRegs_phases_then_the_planning_space_then_the_map():
    """Table 2's budget: the prediction level gets pred_VCReg's E joint steps and P - E
    predictor steps (P predictor updates), then E planning steps and P map steps."""
    trainer, (e1, predictor, e2, h) = _two_level_trainer(3, 10)
    reference = WorldModelTrainer("pred_VCReg", e1, predictor, None,
                                  TrainConfig(steps=3, predictor_steps=10))  # fmt: skip
    phases = [(p.name, p.steps) for p in trainer.phases]
    assert phases == [("joint", 3), ("predictor", 7), ("planning", 3), ("map", 10)]
    assert phases[:2] == [(p.name, p.steps) for p in reference.phases]
    for ours, theirs in zip(trainer.phases[:2], reference.phases, strict=True):
        assert {k: type(v) for k, v in ours.losses.items()} == {
            k: type(v) for k, v in theirs.losses.items()
        }
        assert ours.latent_inputs == theirs.latent_inputs
    assert trainer.updates == {"encoder": 3, "predictor": 10} == reference.updates
    assert trainer.total_steps == 23
    predictor_phase, planning, latent_map = trainer.phases[1:]
    assert predictor_phase.latent_encoders == {"latent": e1}
    assert planning.latent_encoders == {} and planning.trains_encoder
    assert latent_map.latent_encoders == {"latent": e1, "planning_latent": e2}
    assert all(any(m is f for f in latent_map.frozen) for m in (e1, predictor, e2))
    # P = E: no predictor-only phase (as pred_VCReg)
    trainer, _ = _two_level_trainer(3)
    assert [(p.name, p.steps) for p in trainer.phases] == [
        ("joint", 3), ("planning", 3), ("map", 3)
    ]  # fmt: skip
    with pytest.raises(ValueError, match=r"predictor_steps \(2\) must be >= train.steps \(3\)"):
        _two_level_trainer(3, 2)


def test_two_level_trains_each_space_in_its_phase_only(tiny_ws):
    """joint (E1 + predictor) -> predictor -> planning (E2 with L_VF) -> map (h); each freezes
    the others (fed frames throughout: the frozen-encoder phases take frames too)."""
    e1, predictor, e2, h = _two_level_models()
    with pytest.raises(ValueError, match="needs a planning_encoder and a latent_map"):
        WorldModelTrainer("two_level", e1, predictor, EuclideanDistance())
    trainer, (e1, predictor, e2, h) = _two_level_trainer(2, 4, warmup_steps=1)
    names = ["joint", "predictor", "planning", "map"]
    assert [p.name for p in trainer.phases] == names
    rb = tiny_ws.replay_buffer(
        batch_size=4, slice_len=9, generator=torch.Generator().manual_seed(0)
    )
    snap = lambda m: {k: v.clone() for k, v in m.state_dict().items() if v.is_floating_point()}  # noqa: E731
    changed = lambda a, b: any(not torch.equal(a[k], b[k]) for k in a)  # noqa: E731
    states = {"e1": snap(e1), "pred": snap(predictor), "e2": snap(e2), "h": snap(h)}
    expected = {
        "joint": {"e1", "pred"},
        "predictor": {"pred"},
        "planning": {"e2"},
        "map": {"h"},
    }
    for phase in names:
        assert trainer.phase.name == phase
        for _ in range(trainer.phase.steps):
            metrics = trainer.train_step(rb.sample())
        now = {"e1": snap(e1), "pred": snap(predictor), "e2": snap(e2), "h": snap(h)}
        moved = {k for k in now if changed(states[k], now[k])}
        assert moved == expected[phase], f"phase {phase} moved {moved}"
        states = now
    assert trainer.done and "loss_map" in metrics and "loss_value" in trainer.history[4]
    assert {"loss_vcreg_std", "loss_vcreg_cov", "loss_pred"} <= set(trainer.history[0])
    assert set(trainer.history[2]) >= {"loss_pred"} and "loss_vcreg_std" not in trainer.history[2]

    # the checkpoint restores the second encoder and the map too
    state = trainer.state_dict()
    other, (_, _, e2b, hb) = _two_level_trainer(2, 4, warmup_steps=1)
    torch.manual_seed(1)
    for p in list(e2b.parameters()) + list(hb.parameters()):
        p.data.normal_()
    other.load_state_dict(state)
    for a, b in ((e2, e2b), (h, hb)):
        assert all(
            torch.equal(x, y) for x, y in zip(snap(a).values(), snap(b).values(), strict=True)
        )
    # a checkpoint of the former two_level phases (joint E, planning E, map P) is refused
    old = {**state, "phase_steps": [2, 2, 4], "losses": state["losses"][:1] + state["losses"][2:]}
    lengths = r"phase lengths \[2, 2, 4\] \(this run: \[2, 2, 2, 4\]\)"
    with pytest.raises(ValueError, match=lengths):
        other.load_state_dict(old)


def test_two_level_prediction_level_reproduces_pred_VCReg(tiny_ws):
    """Same seed, same data: after its joint and predictor phases, two_level's E_1 and
    predictor are pred_VCReg's, bit for bit (the planning encoder and the map are built after
    them, and those phases draw from the sampling generator only, as pred_VCReg's do)."""

    def train(approach):
        torch.manual_seed(0)  # the recipe's order: E_1, the predictor, then E_2 and h
        e1 = StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=32)
        predictor = Predictor(latent_dim=32, hidden_dims=(64,))
        cfg = TrainConfig(steps=2, predictor_steps=5, optim={"warmup_steps": 1})
        if approach == "two_level":
            e2 = StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=32)
            extra = {"planning_encoder": e2, "latent_map": torch.nn.Linear(32, 32)}
            trainer = WorldModelTrainer(approach, e1, predictor, EuclideanDistance(), cfg, **extra)
        else:
            trainer = WorldModelTrainer(approach, e1, predictor, None, cfg)
        sample = WindowSampler(trainer, tiny_ws, 4, slice_len=9, progress=False,
                               generator=torch.Generator().manual_seed(0))  # fmt: skip
        while not trainer.done and trainer.phase.name in ("joint", "predictor"):
            trainer.train_step(sample())
        return trainer, e1, predictor

    reference, e1_ref, pred_ref = train("pred_VCReg")
    trainer, e1, predictor = train("two_level")
    assert reference.done and trainer.phase.name == "planning" and len(trainer.history) == 5
    assert trainer.history == reference.history
    for ours, theirs in ((e1, e1_ref), (predictor, pred_ref)):
        theirs = theirs.state_dict()
        assert all(torch.equal(v, theirs[k]) for k, v in ours.state_dict().items())


def test_two_level_map_phase_samples_cached_latents_of_both_encoders(tiny_ws):
    """The map phase's windows carry E_1's latents (``latent``) and E_2's
    (``planning_latent``), encoded once: no encoder runs in its steps, and its loss is the one
    computed from the frames of the same windows."""
    trainer, (e1, _, e2, h) = _two_level_trainer(1, 2, warmup_steps=0)
    gen = torch.Generator().manual_seed(0)
    sample = WindowSampler(trainer, tiny_ws, 4, slice_len=9, generator=gen, progress=False)
    while trainer.phase.name != "map":
        trainer.train_step(sample())
    # a latent batch without E_2's latents (and no frames) is refused with what it lacks
    latents = tiny_ws.encode_latents(e1).replay_buffer(4, 9).sample()
    with pytest.raises(ValueError, match=r"the batch lacks \['planning_latent'\]"):
        trainer.train_step(latents)
    calls = []
    for encoder in (e1, e2):
        encoder.register_forward_hook(lambda m, args, out: calls.append(m))
    for _ in range(2):
        same = torch.Generator()
        same.set_state(gen.get_state())  # the frame windows the sampler will draw
        batch = sample()  # (the first: encodes the dataset with both encoders, once)
        pixels = tiny_ws.replay_buffer(4, 9, generator=same).sample()
        assert "pixels" not in batch.keys() and {"latent", "planning_latent"} <= batch.keys()
        assert torch.equal(batch["episode"], pixels["episode"])
        assert torch.equal(batch["step"], pixels["step"])
        e1.eval(), e2.eval()
        with torch.no_grad():
            expected = trainer.phase.losses["map"](pixels)
        calls.clear()
        metrics = trainer.train_step(batch)
        assert calls == [], "the map phase must not run an encoder per step"
        assert metrics["loss_map"] == pytest.approx(expected["loss_map"].item(), rel=1e-5)
        assert metrics["map/map_r2"] == pytest.approx(expected["map_r2"].item(), rel=1e-4)
    assert trainer.done and sample.encode_seconds > 0


def test_latent_map_loss_learns_a_map_between_two_spaces():
    """h regressed onto a second space that is a fixed nonlinear function of the first: R^2 -> ~1."""
    from tensordict import TensorDict

    from torchrl_jepa.objectives import LatentMapLoss

    torch.manual_seed(0)
    e1 = torch.nn.Sequential(torch.nn.Flatten(-3), torch.nn.Linear(2 * 4 * 4, 8))
    mix = torch.nn.Linear(8, 6)
    e2 = torch.nn.Sequential(e1, mix, torch.nn.Tanh())
    for p in list(e1.parameters()) + list(mix.parameters()):
        p.requires_grad_(False)
    h = torch.nn.Sequential(torch.nn.Linear(8, 64), torch.nn.GELU(), torch.nn.Linear(64, 6))
    loss_fn = LatentMapLoss(e1, e2, h)
    opt = torch.optim.Adam(h.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(0)
    first = None
    for _ in range(400):
        td = TensorDict(pixels=torch.rand(16, 3, 2, 4, 4, generator=gen), batch_size=[16, 3])
        out = loss_fn(td)
        first = out["map_r2"].item() if first is None else first
        opt.zero_grad()
        out["loss_map"].backward()
        opt.step()
    assert first < 0.2 and out["map_r2"].item() > 0.97
    with pytest.raises(ValueError, match="does not match the target encoder's latents"):
        LatentMapLoss(e1, e2, torch.nn.Linear(8, 5))(td)


def test_latent_map_loss_reads_precomputed_latents_of_both_encoders():
    """With ``set_keys(latent=..., planning_latent=...)`` the loss runs neither encoder where
    the window carries their latents, and gives the loss of the frames; without, it encodes."""
    from tensordict import TensorDict

    from torchrl_jepa.objectives import LatentMapLoss

    torch.manual_seed(0)
    e1 = torch.nn.Sequential(torch.nn.Flatten(-3), torch.nn.Linear(2 * 4 * 4, 8))
    e2 = torch.nn.Sequential(torch.nn.Flatten(-3), torch.nn.Linear(2 * 4 * 4, 6))
    loss_fn = LatentMapLoss(e1, e2, torch.nn.Linear(8, 6))
    pixels = torch.rand(3, 5, 2, 4, 4)
    frames = TensorDict(pixels=pixels, batch_size=[3, 5])
    expected = loss_fn(frames)
    with torch.no_grad():
        cached = TensorDict(latent=e1(pixels), planning_latent=e2(pixels), batch_size=[3, 5])
    with pytest.raises(KeyError, match="no 'pixels' entry"):  # keys not set: not read
        loss_fn(cached)
    loss_fn.set_keys(latent="latent", planning_latent="planning_latent")
    calls = []
    for encoder in (e1, e2):
        encoder.register_forward_hook(lambda m, args, out: calls.append(m))
    out = loss_fn(cached)
    assert calls == []
    torch.testing.assert_close(out["loss_map"], expected["loss_map"])
    torch.testing.assert_close(out["map_r2"], expected["map_r2"])
    out["loss_map"].backward()  # h learns from the cached latents
    assert loss_fn.latent_map.weight.grad is not None
    torch.testing.assert_close(loss_fn(frames)["loss_map"], expected["loss_map"])  # frames too
    assert len(calls) == 2
    with pytest.raises(ValueError, match=r"'planning_latent' must have shape \[3, 5, D_2\]"):
        loss_fn(cached.set("planning_latent", torch.zeros(3, 5)))
    with pytest.raises(
        KeyError, match="no 'pixels' for the target encoder and no 'planning_latent'"
    ):
        loss_fn(TensorDict(latent=cached["latent"], batch_size=[3, 5]))


def test_mapped_distance_measures_in_the_second_space():
    from torchrl_jepa.models import MappedDistance

    h = torch.nn.Linear(4, 3)
    d = MappedDistance(h, EuclideanDistance())
    x, y = torch.randn(5, 4), torch.randn(5, 4)
    assert torch.allclose(d(x, y), (h(x) - h(y)).norm(dim=-1), atol=1e-6)
    assert d.pairwise(x, y).shape == (5, 5)
