"""Tests of JEPAPredictionLoss (L_pred), in the style of TorchRL's test/objectives/test_iql.py."""

import contextlib
import copy
import warnings

import pytest
import torch
from helpers import check_td_steady
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.models.predictor import Predictor
from torchrl_jepa.objectives.prediction import JEPAPredictionLoss
from torchrl_jepa.objectives.vcreg import VCRegLoss

torch.set_num_threads(min(2, torch.get_num_threads()))

OBS, LATENT, ACT = 6, 3, 2


class ToyEncoder(nn.Module):
    """MLP with the encoder call signature ``encoder(pixels)`` on float "pixels" vectors."""

    def __init__(self, obs_dim=OBS, latent_dim=LATENT, hidden=16, proprio_dim=0):
        super().__init__()
        self.proprio_dim = proprio_dim
        self.latent_dim = latent_dim
        self.net = nn.Sequential(
            nn.Linear(obs_dim + proprio_dim, hidden), nn.Tanh(), nn.Linear(hidden, latent_dim)
        )

    def forward(self, pixels, proprio=None):
        if proprio is not None:
            pixels = torch.cat([pixels, proprio], -1)
        return self.net(pixels)


class Observed(nn.Module):
    """A fixed encoder of 2-d observations: ``z`` is the observation itself."""

    latent_dim = 2

    def forward(self, pixels):
        return pixels


def toy_predictor(latent_dim=LATENT, hidden=(16,), residual=False):
    return Predictor(latent_dim=latent_dim, action_dim=ACT, hidden_dims=hidden, residual=residual)


def toy_window(batch=4, frames=6, obs_dim=OBS, seed=0, proprio=False):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(
        pixels=torch.randn(batch, frames, obs_dim, generator=g),
        action=torch.randn(batch, frames, ACT, generator=g),
        episode=torch.arange(batch)[:, None].expand(batch, frames).clone(),
        step=torch.arange(frames).expand(batch, frames).clone(),
        batch_size=[batch, frames],
    )
    if proprio:
        td["velocity"] = torch.randn(batch, frames, 2, generator=g)
    return td


def make_loss(target="online", seed=0, **kwargs):
    torch.manual_seed(seed)
    return JEPAPredictionLoss(ToyEncoder(), toy_predictor(), target=target, **kwargs)


@contextlib.contextmanager
def no_updater_warning():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def grads(params):
    return [p.grad for p in params]


def manual_rollout(predictor, z0, actions):
    z, out = z0, []
    for t in range(actions.shape[1]):
        z = predictor(z, actions[:, t])
        out.append(z)
    return torch.stack(out, 1)


# --------------------------------------------------------------------------- outputs


@pytest.mark.parametrize("target", ["online", "detach", "ema"])
@pytest.mark.parametrize("teacher_forcing", [False, True])
def test_outputs_and_input_unchanged(target, teacher_forcing):
    loss = make_loss(target, teacher_forcing=teacher_forcing)
    td = toy_window()
    with check_td_steady(td), no_updater_warning():
        out = loss(td)
    assert set(out.keys()) == set(loss.out_keys)
    assert out.batch_size == torch.Size([])
    for key in loss.out_keys:
        assert out[key].shape == torch.Size([]) and torch.isfinite(out[key])
    for key in ("pred_error_first", "pred_error_last", "latent_std"):
        assert not out[key].requires_grad
    assert out["loss_pred"].requires_grad
    assert loss.in_keys == ["pixels", "action"]


def test_parameters_unique_and_predictor_once():
    loss = make_loss("ema")
    params = list(loss.parameters())
    assert len({id(p) for p in params}) == len(params)
    names = [n for n, _ in loss.named_parameters()]
    assert not any("target" in n for n in names)
    pred_ids = [id(p) for p in loss.predictor.parameters()]
    assert all(sum(id(p) == i for p in params) == 1 for i in pred_ids)
    enc_ids = {id(p) for p in loss.encoder.parameters()}
    assert enc_ids <= {id(p) for p in params}
    assert len(params) == len(pred_ids) + len(enc_ids)
    buffers = [id(b) for b in loss.buffers()]
    assert len(set(buffers)) == len(buffers)


# --------------------------------------------------------------------------- gradients


def test_online_grad_reaches_encoder_and_predictor():
    loss = make_loss("online")
    loss(toy_window())["loss_pred"].backward()
    for p in loss.parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "target, teacher_forcing, has_grad",
    [
        # open loop: only z_0 enters the predictor; the targets z_1..z_T carry gradient iff online
        ("online", False, [True] * 6),
        ("detach", False, [True] + [False] * 5),
        # teacher forcing: z_0..z_{T-1} are inputs; z_T only ever is a target
        ("online", True, [True] * 6),
        ("detach", True, [True] * 5 + [False]),
    ],
)
def test_target_gradient_isolated(target, teacher_forcing, has_grad):
    """With a precomputed leaf ``latent``, see which frames' latents receive a gradient."""
    loss = make_loss(target, teacher_forcing=teacher_forcing)
    loss.set_keys(latent="latent")
    td = toy_window()
    latent = torch.randn(4, 6, LATENT, requires_grad=True)
    td["latent"] = latent
    loss(td)["loss_pred"].backward()
    frame_has_grad = (latent.grad.abs().sum((0, 2)) > 0).tolist()
    assert frame_has_grad == has_grad
    # a given latent is used as-is: the encoder is not called
    assert all(p.grad is None for p in loss.encoder.parameters())


def test_detach_grads_match_manual():
    loss = make_loss("detach")
    td = toy_window()
    loss(td)["loss_pred"].backward()
    got = [p.grad.clone() for p in loss.parameters()]
    loss.zero_grad()
    z = loss.encoder(td["pixels"])
    preds = manual_rollout(loss.predictor, z[:, 0], td["action"][:, :-1])
    ((preds - z[:, 1:].detach()) ** 2).mean().backward()
    for g, p in zip(got, loss.parameters(), strict=True):
        torch.testing.assert_close(g, p.grad)


def test_ema_target_gets_no_grad_and_soft_update_moves_it():
    loss = make_loss("ema")
    assert loss.has_target
    with pytest.warns(UserWarning, match="No target network updater"):
        loss(toy_window())
    updater = SoftUpdate(loss, tau=0.25)
    target = loss.target_encoder_params
    online = loss.encoder_params
    for key, value in target.items(True, True):
        assert not value.requires_grad
        torch.testing.assert_close(value, online.get(key).data)  # SoftUpdate.init_()
    out = loss(toy_window())
    out["loss_pred"].backward()
    assert all(v.grad is None for v in target.values(True, True))
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.parameters())
    # the targets come from the target copy: while it equals the online encoder, same as detach
    ref = make_loss("detach")
    torch.testing.assert_close(out["loss_pred"], ref(toy_window())["loss_pred"])

    old = target.clone()
    with torch.no_grad():
        for p in loss.encoder.parameters():
            p.add_(1.0)
    updater.step()
    for key, value in target.items(True, True):
        expected = old.get(key) + 0.25 * (online.get(key).data - old.get(key))
        torch.testing.assert_close(value, expected)
    # now the EMA targets differ from the online ones
    assert not torch.allclose(loss(toy_window())["loss_pred"], ref(toy_window())["loss_pred"])


def test_ema_flag():
    with pytest.raises(ValueError, match="ema"):
        make_loss("ema", ema=False)
    loss = make_loss("online")
    assert not loss.has_target
    with pytest.raises(RuntimeError, match="without target parameters"):
        loss.target_latents(toy_window())
    loss = make_loss("online", ema=True)  # an EMA copy the loss does not use
    assert loss.has_target
    SoftUpdate(loss, tau=0.1)
    ref = make_loss("online")
    torch.testing.assert_close(loss(toy_window())["loss_pred"], ref(toy_window())["loss_pred"])


@pytest.mark.parametrize("target", ["online", "detach", "ema"])
def test_frozen_encoder_only_predictor_trains(target):
    loss = make_loss(target, train_encoder=False)
    loss.set_keys(latent="latent")
    if target == "ema":
        SoftUpdate(loss, tau=0.1)
    td = toy_window()
    td_lat = td.clone()
    td_lat["latent"] = torch.randn(4, 6, LATENT, requires_grad=True)
    for batch in (td, td_lat):
        out = loss(batch)
        out["loss_pred"].backward()
        assert all(p.grad is None for p in loss.encoder.parameters())
        assert all(
            p.grad is not None and p.grad.abs().sum() > 0 for p in loss.predictor.parameters()
        )
        loss.zero_grad()
    assert td_lat["latent"].grad is None
    assert loss.encoder.training  # the mode is restored


# --------------------------------------------------------------------------- hand computation


@pytest.mark.parametrize("residual", [False, True])
def test_open_loop_matches_manual_loop(residual):
    torch.manual_seed(0)
    loss = JEPAPredictionLoss(ToyEncoder(), toy_predictor(residual=residual), reduction="none")
    td = toy_window(batch=3, frames=5)
    out = loss(td)
    with torch.no_grad():
        z = loss.encoder(td["pixels"])
        z_hat = z[:, 0]
        per_step = []
        for t in range(4):  # T = 4 steps: actions a_0..a_3, the last frame's action is unused
            z_hat = loss.predictor(z_hat, td["action"][:, t])
            per_step.append(((z_hat - z[:, t + 1]) ** 2).mean(-1))
        err = torch.stack(per_step, 1)
    assert out["loss_pred"].shape == (3, 4)
    torch.testing.assert_close(out["loss_pred"], err)
    torch.testing.assert_close(out["pred_error_first"], err[:, 0].mean())
    torch.testing.assert_close(out["pred_error_last"], err[:, -1].mean())
    torch.testing.assert_close(out["latent_std"], z.std(0).mean())
    # the last action never matters
    td2 = td.clone()
    td2["action"][:, -1] = 100.0
    torch.testing.assert_close(loss(td2)["loss_pred"], err)


def test_teacher_forcing_matches_manual():
    loss = make_loss("online", teacher_forcing=True, reduction="none")
    td = toy_window(batch=3, frames=5)
    out = loss(td)
    with torch.no_grad():
        z = loss.encoder(td["pixels"])
        err = torch.stack(
            [
                ((loss.predictor(z[:, t], td["action"][:, t]) - z[:, t + 1]) ** 2).mean(-1)
                for t in range(4)
            ],
            1,
        )
    torch.testing.assert_close(out["loss_pred"], err)


def test_reduction_consistent():
    td = toy_window()
    none = make_loss(reduction="none")(td)["loss_pred"]
    mean = make_loss(reduction="mean")(td)["loss_pred"]
    total = make_loss(reduction="sum")(td)["loss_pred"]
    assert none.shape == (4, 5) and mean.shape == total.shape == ()
    torch.testing.assert_close(none.mean(), mean)
    torch.testing.assert_close(none.sum(), total)
    with pytest.raises(ValueError, match="reduction"):
        make_loss(reduction="max")


def test_a_latent_entry_is_read_only_when_asked_for():
    """An entry that happens to be called ``latent`` (even of the wrong size) is not taken for
    precomputed latents: the encoder runs and trains."""
    loss = make_loss("online")
    td = toy_window().set("latent", torch.zeros(4, 6, 3))
    loss(td)["loss_pred"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.encoder.parameters())


def test_given_latent_used_as_is():
    loss = make_loss("online", reduction="none")
    loss.set_keys(latent="latent")
    td = toy_window()
    latent = torch.randn(4, 6, LATENT)
    td_lat = td.exclude("pixels").set("latent", latent)
    out = loss(td_lat)
    with torch.no_grad():
        preds = manual_rollout(loss.predictor, latent[:, 0], td["action"][:, :-1])
    torch.testing.assert_close(out["loss_pred"], ((preds - latent[:, 1:]) ** 2).mean(-1))


# --------------------------------------------------------------------------- keys, state


def test_set_keys():
    loss = make_loss("online")
    td = toy_window()
    ref = loss(td)["loss_pred"]
    loss.set_keys(pixels="obs", action=("agent", "act"))
    assert loss.tensor_keys.pixels == "obs"
    assert loss.in_keys == ["obs", ("agent", "act")]
    renamed = TensorDict(
        {"obs": td["pixels"], ("agent", "act"): td["action"]}, batch_size=td.batch_size
    )
    torch.testing.assert_close(loss(renamed)["loss_pred"], ref)
    with pytest.raises(KeyError):
        loss(td)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(observation="obs")
    loss.set_keys(pixels=None, action=None)  # back to the defaults
    assert loss.tensor_keys.pixels == "pixels" and loss.tensor_keys.action == "action"
    assert loss.tensor_keys.latent is None and loss.tensor_keys.proprio == "velocity"


def test_proprio_key():
    torch.manual_seed(0)
    loss = JEPAPredictionLoss(ToyEncoder(proprio_dim=2), toy_predictor())
    td = toy_window(proprio=True)
    assert loss.in_keys == ["pixels", "velocity", "action"]
    ref = loss(td)["loss_pred"]
    loss.set_keys(proprio="vel")
    torch.testing.assert_close(loss(td.rename_key_("velocity", "vel"))["loss_pred"], ref)


def test_state_dict_round_trip():
    loss = make_loss("ema", seed=0)
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for p in loss.parameters():
            p.add_(0.1)
    updater.step()
    state = loss.state_dict()
    assert any(k.startswith("target_encoder_params.") for k in state)
    other = make_loss("ema", seed=1)
    SoftUpdate(other, tau=0.5)
    td = toy_window()
    assert not torch.allclose(other(td)["loss_pred"], loss(td)["loss_pred"])
    other.load_state_dict(state)
    torch.testing.assert_close(other(td)["loss_pred"], loss(td)["loss_pred"])
    for key, value in state.items():
        torch.testing.assert_close(other.state_dict()[key], value)


# --------------------------------------------------------------------------- bad input


def test_bad_inputs():
    loss = make_loss("online")
    with pytest.raises(ValueError, match="at least 2 frames, got 1"):
        loss(toy_window(frames=1))
    td = toy_window()
    td["action"] = torch.randn(4, 6, 3)
    with pytest.raises(ValueError, match=r"\[B, T\+1, A\] = \[4, 6, 2\], got \[4, 6, 3\]"):
        loss(td)
    td = toy_window()
    td["pixels"][1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        loss(td)
    with pytest.raises(ValueError, match="batch_size"):
        loss(toy_window()[0])
    with pytest.raises(KeyError, match=r"no 'pixels' entry \(precomputed latents are read only"):
        loss(toy_window().exclude("pixels"))
    with pytest.raises(KeyError, match="action"):
        loss(toy_window().exclude("action"))
    with pytest.raises(ValueError, match=r"one of \('online', 'detach', 'ema'\).*'stopgrad'"):
        make_loss("stopgrad")
    with pytest.raises(TypeError, match=r"predictor\(z, a\) -> z, got int"):
        JEPAPredictionLoss(ToyEncoder(), 3)


class OneStep(nn.Module):
    """What every user has: ``(z, a) -> z``, no rollout method."""

    def __init__(self, out_dim=LATENT):
        super().__init__()
        self.net = nn.Linear(LATENT + ACT, out_dim)

    def forward(self, z, a):
        return self.net(torch.cat([z, a], -1))


def test_a_plain_one_step_predictor_is_rolled_out():
    torch.manual_seed(0)
    predictor = OneStep()
    loss = JEPAPredictionLoss(ToyEncoder(), predictor, target="detach", reduction="none")
    td = toy_window()
    out = loss(td)
    with torch.no_grad():
        z = loss.encoder(td["pixels"])
        preds = manual_rollout(predictor, z[:, 0], td["action"][:, :-1])
    torch.testing.assert_close(out["loss_pred"], ((preds - z[:, 1:]) ** 2).mean(-1))
    out["loss_pred"].mean().backward()
    assert predictor.net.weight.grad.abs().sum() > 0
    # a predictor of the wrong output size is named
    bad = JEPAPredictionLoss(ToyEncoder(), OneStep(out_dim=LATENT + 1), target="detach")
    with pytest.raises(
        ValueError, match=r"predictor OneStep\(z \[B, D\], a \[B, A\]\) must return"
    ):
        bad(td)


# --------------------------------------------------------------------------- real window


def test_real_window_small_encoder(window):
    torch.manual_seed(0)
    encoder = StateEncoder.small()
    predictor = Predictor(latent_dim=512, action_dim=window["action"].shape[-1])
    loss = JEPAPredictionLoss(encoder, predictor)
    with check_td_steady(window):
        out = loss(window)
    assert all(torch.isfinite(out[k]) for k in loss.out_keys)
    out["loss_pred"].backward()
    assert all(p.grad is not None for p in encoder.parameters())
    assert all(p.grad is not None for p in predictor.parameters())
    assert encoder.head.weight.grad.abs().sum() > 0

    # Sep phase 2: the encoder is frozen, BatchNorm statistics included
    frozen = JEPAPredictionLoss(encoder, predictor, train_encoder=False)
    frozen.zero_grad()
    stats = copy.deepcopy(dict(encoder.named_buffers()))
    frozen(window)["loss_pred"].backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert all(p.grad is not None for p in predictor.parameters())
    for name, buf in encoder.named_buffers():
        assert torch.equal(buf, stats[name]), name
    assert encoder.training


# --------------------------------------------------------------------------- learning


class LinearToySystem:
    """Hidden 2-D state ``s' = A s + B a`` observed through ``o = M s`` (8-D)."""

    def __init__(self, obs_dim=8, seed=0):
        self.g = torch.Generator().manual_seed(seed)
        th = torch.tensor(0.3)
        rot = torch.stack([torch.stack([th.cos(), -th.sin()]), torch.stack([th.sin(), th.cos()])])
        self.A = 0.95 * rot
        self.B = 0.5 * torch.eye(2)
        self.M = torch.randn(obs_dim, 2, generator=self.g)

    def sample(self, batch, steps):
        s = torch.randn(batch, 2, generator=self.g)
        a = torch.randn(batch, steps + 1, 2, generator=self.g)
        states = [s]
        for t in range(steps):
            s = s @ self.A.T + a[:, t] @ self.B.T
            states.append(s)
        states = torch.stack(states, 1)
        td = TensorDict(
            pixels=states @ self.M.T,
            action=a,
            episode=torch.arange(batch)[:, None].expand(batch, steps + 1).clone(),
            step=torch.arange(steps + 1).expand(batch, steps + 1).clone(),
            batch_size=[batch, steps + 1],
        )
        return td, states


def train_toy(target, vcreg, steps, weight_decay, seed=0):
    torch.manual_seed(seed)
    system = LinearToySystem(seed=seed)
    encoder = nn.Sequential(nn.Linear(8, 32), nn.ReLU(), nn.Linear(32, 2))
    predictor = Predictor(latent_dim=2, action_dim=2, hidden_dims=(64,), residual=True)
    pred_loss = JEPAPredictionLoss(encoder, predictor, target=target)
    reg_loss = VCRegLoss(encoder) if vcreg else None  # PLDM Wall coefficients 3.0 / 6.9238
    opt = torch.optim.Adam(pred_loss.parameters(), lr=3e-3, weight_decay=weight_decay)

    def evaluate():
        system.g.manual_seed(1234)
        td, states = system.sample(512, 8)
        with torch.no_grad():
            err = pred_loss(td)["loss_pred"].item()
            z = encoder(td["pixels"])
        std = z.std(0).mean(0)  # per latent dim, averaged over time
        # linear probe of the hidden state from the latents
        x = torch.cat([z.reshape(-1, 2), torch.ones(z.shape[0] * z.shape[1], 1)], 1)
        y = states.reshape(-1, 2)
        sol = torch.linalg.lstsq(x, y).solution
        r2 = 1 - ((x @ sol - y) ** 2).sum() / ((y - y.mean(0)) ** 2).sum()
        return {"err": err, "norm_err": err / z.var(0).mean().item(), "std": std, "r2": r2.item()}

    start = evaluate()
    system.g.manual_seed(seed)
    for _ in range(steps):
        td, _ = system.sample(64, 8)
        loss = pred_loss(td)["loss_pred"]
        if reg_loss is not None:
            out = reg_loss(td)
            loss = loss + out["loss_vcreg_std"] + out["loss_vcreg_cov"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return start, evaluate()


def _fmt(name, start, end):
    return (
        f"{name}: pred error {start['err']:.4f} -> {end['err']:.4f} "
        f"(normalised by latent variance {start['norm_err']:.3f} -> {end['norm_err']:.4f}), "
        f"latent std per dim {start['std'].tolist()} -> {end['std'].tolist()}, "
        f"state probe R2 {start['r2']:.3f} -> {end['r2']:.3f}"
    )


@pytest.mark.slow
def test_learning_vcreg_online_targets_no_collapse(one_thread):
    start, end = train_toy("online", vcreg=True, steps=400, weight_decay=3e-2)
    print(_fmt("L_pred + VCReg (online targets)", start, end))
    assert end["err"] < 0.25 * start["err"]
    assert end["norm_err"] < 0.1 < start["norm_err"]
    assert end["std"].min() > 0.8
    assert end["r2"] > 0.9


@pytest.mark.slow
def test_learning_detach_alone_collapses(one_thread):
    # Same optimiser as above (Adam, weight decay 3e-2): with stop-gradient targets nothing in
    # L_pred resists the shrinkage, and the latents collapse. (Without weight decay this
    # deterministic, fully predictable toy system does not collapse under "detach".)
    start, end = train_toy("detach", vcreg=False, steps=800, weight_decay=3e-2)
    print(_fmt("L_pred alone (detach targets)", start, end))
    assert end["std"].max() < 0.1 * start["std"].min()


@pytest.mark.slow
def test_learning_online_alone_collapses(one_thread):
    # Gradient into the targets and no regulariser: the constant encoder is the optimum.
    start, end = train_toy("online", vcreg=False, steps=400, weight_decay=0.0)
    print(_fmt("L_pred alone (online targets)", start, end))
    assert end["std"].max() < 0.1 * start["std"].min()


def test_input_checks_can_be_switched_off():
    """The NaN checks of float inputs are host syncs: ``check_inputs = False`` drops them (for
    torch.vmap or a GPU loop); they are on by default."""
    loss = make_loss("detach")
    td = toy_window()
    td["pixels"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        loss(td)
    loss.check_inputs = False
    assert torch.isnan(loss(td)["loss_pred"])  # computed, not checked
    # and the loss maps over a batch of window batches with torch.vmap
    clean = toy_window()

    def batch_loss(pixels, action):
        window = TensorDict(pixels=pixels, action=action, batch_size=pixels.shape[:2])
        return loss(window)["loss_pred"]

    stacked = [clean[k][None].expand(3, *clean[k].shape) for k in ("pixels", "action")]
    mapped = torch.vmap(batch_loss)(*stacked)
    torch.testing.assert_close(mapped, loss(clean)["loss_pred"].expand(3))


def test_a_plain_function_is_a_fixed_encoder():
    """A function of the frames is accepted as an encoder without parameters."""
    torch.manual_seed(0)
    loss = JEPAPredictionLoss(lambda px: px[..., :LATENT] * 2.0, toy_predictor(), target="detach")
    out = loss(toy_window())
    out["loss_pred"].backward()
    assert len(list(loss.encoder.parameters())) == 0
    assert all(p.grad is not None for p in loss.predictor.parameters())
    with pytest.raises(
        TypeError, match="encoder must be an nn.Module or a function of the frames, got str"
    ):
        JEPAPredictionLoss("encoder", toy_predictor())


def test_a_flat_slice_sampler_batch_is_refused_with_the_reshape():
    """A stock SliceSampler batch ([B * T], output_layout="flat") names the one-line fix."""
    from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

    window = toy_window(batch=4, frames=6)
    data = window.reshape(-1)
    data["episode"] = data["episode"].clone()
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(24), sampler=SliceSampler(slice_len=6, traj_key="episode"),
        batch_size=12,
    )  # fmt: skip
    buffer.extend(data)
    flat = buffer.sample()
    assert flat.batch_dims == 1
    loss = make_loss("detach")
    with pytest.raises(
        ValueError, match=r"flat SliceSampler batch: reshape it with batch.reshape\(-1, slice_len\)"
    ):
        loss(flat)
    out = loss(flat.reshape(-1, 6))  # the fix
    assert torch.isfinite(out["loss_pred"])


# --------------------------------------------------------------------------- the planning distance term


def toy_distance(latent_dim=LATENT, out_dim=2, seed=1):
    """A planning distance on a learned linear head: ``||h(x) - h(y)||``."""
    from torchrl_jepa.models import MappedDistance, make_distance

    torch.manual_seed(seed)
    return MappedDistance(nn.Linear(latent_dim, out_dim), make_distance("euclidean", out_dim))


def test_the_distance_term_matches_a_hand_computation():
    distance = toy_distance()
    plain = make_loss("detach")
    loss = make_loss("detach", distance=distance, distance_coeff=0.5)
    td = toy_window()
    out, base = loss(td), plain(td)
    z = loss.encoder(td["pixels"])
    preds = manual_rollout(loss.predictor, z[:, 0], td["action"][:, :-1])
    err = (preds - z[:, 1:]).pow(2).mean(-1)
    d = distance(preds, z[:, 1:])
    torch.testing.assert_close(out["loss_pred"], (err + 0.5 * d.pow(2)).mean())
    torch.testing.assert_close(out["pred_distance_last"], d[:, -1].mean())
    assert "pred_distance_last" in loss.out_keys and "pred_distance_last" not in plain.out_keys
    unused = make_loss("detach", distance=distance, distance_coeff=0.0)  # λ = 0: the paper's
    torch.testing.assert_close(unused(td)["loss_pred"], base["loss_pred"])
    assert "pred_distance_last" not in unused(td).keys() and unused.distance is None


def test_the_distance_is_frozen_with_the_encoder():
    distance = toy_distance()
    loss = make_loss("detach", train_encoder=False, distance=distance, distance_coeff=1.0)
    loss(toy_window())["loss_pred"].backward()
    assert all(p.grad is None for p in distance.parameters())  # no gradient to the head
    assert all(p.requires_grad for p in distance.parameters())  # flags restored
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.predictor.parameters())
    joint = make_loss("online", distance=toy_distance(), distance_coeff=1.0)
    joint(toy_window())["loss_pred"].backward()
    assert all(p.grad is not None for p in joint.distance.parameters())  # trained jointly


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"distance_coeff": -1.0, "distance": toy_distance()}, "distance_coeff must be"),
        ({"distance_coeff": float("nan"), "distance": toy_distance()}, "distance_coeff must be"),
        ({"distance_coeff": 1.0}, "needs a planning distance"),
    ],
)
def test_bad_distance_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_loss("detach", **kwargs)


def test_learning_the_distance_term_spends_the_predictor_where_the_planner_reads(one_thread):
    """``z' = z + a`` in 2-D through a predictor that can carry one direction of the action only
    (a rank-1 bottleneck): L_pred alone spends it on the action's larger coordinate (std 1), a
    head reading only the other one (std 0.5) sees the whole error; with λ d^2 on that head the
    bottleneck carries what the head reads, and its error there falls to a fraction."""

    class Bottleneck(nn.Module):
        action_dim = 2

        def __init__(self):
            super().__init__()
            self.down, self.up = nn.Linear(4, 1), nn.Linear(1, 2)

        def forward(self, z, a):
            return z + self.up(self.down(torch.cat([z, a], -1)))

    def head_error(coeff: float) -> float:
        from torchrl_jepa.models import MappedDistance, make_distance

        head = nn.Linear(2, 1, bias=False)
        head.weight.data = torch.tensor([[0.0, 1.0]])  # reads the second coordinate only
        distance = MappedDistance(head, make_distance("euclidean", 1))
        torch.manual_seed(0)
        predictor = Bottleneck()
        loss = JEPAPredictionLoss(Observed(), predictor, target="detach", train_encoder=False,
                                  distance=distance, distance_coeff=coeff)  # fmt: skip
        opt = torch.optim.Adam(predictor.parameters(), lr=1e-2)
        g = torch.Generator().manual_seed(0)
        scale = torch.tensor([1.0, 0.5])
        for _ in range(300):
            a = torch.randn(64, 3, 2, generator=g) * scale
            s0 = torch.randn(64, 1, 2, generator=g)
            td = TensorDict(pixels=torch.cat([s0, s0 + a[:, :-1].cumsum(1)], 1), action=a,
                            batch_size=[64, 3])  # fmt: skip
            opt.zero_grad()
            loss(td)["loss_pred"].backward()
            opt.step()
        with torch.no_grad():
            a, s = torch.randn(512, 2, generator=g) * scale, torch.randn(512, 2, generator=g)
            return distance(predictor(s, a), s + a).mean().item()

    plain, weighted = head_error(0.0), head_error(4.0)
    assert plain > 0.3 and weighted < 0.25 * plain, (weighted, plain)


# --------------------------------------------------------------------------- per-step weights


def test_step_weights_match_a_hand_computation_and_ones_change_nothing():
    td = toy_window()
    plain, weighted = make_loss("detach", reduction="none"), make_loss("detach", weighted=True)
    assert "step_weight" in weighted.in_keys and "step_weight" not in plain.in_keys
    err = plain(td)["loss_pred"]  # [B, T]
    w = torch.rand(4, 6, generator=torch.Generator().manual_seed(1)) * 3
    out = weighted(td.clone().set("step_weight", w))
    expected = (err * w[:, :-1]).mean() / w[:, :-1].mean()  # the last frame's weight is unused
    torch.testing.assert_close(out["loss_pred"], expected)
    ones = weighted(td.clone().set("step_weight", torch.ones(4, 6)))["loss_pred"]
    torch.testing.assert_close(ones, err.mean())
    custom = make_loss("detach", weighted=True)
    custom.set_keys(step_weight="w")
    torch.testing.assert_close(custom(td.clone().set("w", w))["loss_pred"], expected)


@pytest.mark.parametrize(
    "weight, error, match",
    [
        (None, KeyError, "needs the window's 'step_weight' entry"),
        (torch.ones(4, 6, 1), ValueError, r"shape \[B, T\+1\] = \[4, 6\], got \[4, 6, 1\]"),
        (-torch.ones(4, 6), ValueError, "'step_weight' must be finite and >= 0"),
        (torch.full((4, 6), float("nan")), ValueError, "must be finite and >= 0"),
    ],
)
def test_bad_step_weights_are_named(weight, error, match):
    td = toy_window()
    if weight is not None:
        td.set("step_weight", weight)
    with pytest.raises(error, match=match):
        make_loss("detach", weighted=True)(td)


def test_learning_weights_spend_a_small_predictor_on_the_weighted_steps(one_thread):
    """``z' = z + a`` on free steps, ``z' = z`` on blocked ones (10 %, flagged in the state): a
    linear predictor cannot gate the action by the flag, so least squares moves it by ``alpha
    a`` with ``alpha`` the weighted share of free steps: 0.9 unweighted, 0.5 with the blocked
    steps weighted 9. Its error on the blocked steps falls by ~half, on the free ones it rises."""

    class Linear(nn.Module):
        action_dim = 1

        def __init__(self):
            super().__init__()
            self.net = nn.Linear(3, 2)

        def forward(self, z, a):
            return z + self.net(torch.cat([z, a], -1))

    g = torch.Generator().manual_seed(0)
    n = 4096
    blocked = torch.rand(n, generator=g) < 0.1
    pos, a = torch.randn(n, generator=g), torch.randn(n, 1, generator=g)
    z0 = torch.stack([pos, blocked.float()], -1)
    z1 = torch.stack([pos + torch.where(blocked, 0.0, a[:, 0]), blocked.float()], -1)
    window = TensorDict(
        pixels=torch.stack([z0, z1], 1), action=torch.stack([a, a], 1), batch_size=[n, 2]
    )

    def errors(blocked_weight: float) -> tuple[float, float]:
        torch.manual_seed(0)
        predictor = Linear()
        loss = JEPAPredictionLoss(Observed(), predictor, target="detach", train_encoder=False,
                                  weighted=True)  # fmt: skip
        w = torch.where(blocked, blocked_weight, 1.0)[:, None].expand(n, 2)
        td = window.clone().set("step_weight", w.clone())
        opt = torch.optim.Adam(predictor.parameters(), lr=3e-2)
        for _ in range(300):
            opt.zero_grad()
            loss(td)["loss_pred"].backward()
            opt.step()
        with torch.no_grad():
            err = (predictor(z0, a) - z1).pow(2).sum(-1)
        return float(err[blocked].mean()), float(err[~blocked].mean())

    blocked_plain, free_plain = errors(1.0)
    blocked_weighted, free_weighted = errors(9.0)
    assert blocked_plain == pytest.approx(0.81, rel=0.15)  # alpha 0.9: (0.9 a)^2
    assert blocked_weighted == pytest.approx(0.25, rel=0.2)  # alpha 0.5
    assert free_weighted > free_plain
