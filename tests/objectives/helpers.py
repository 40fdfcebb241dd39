"""Shared checks of the loss tests (TorchRL's test_iql.py style)."""

import contextlib


@contextlib.contextmanager
def check_td_steady(td):
    """The wrapped code must leave the TensorDict's keys and values unchanged."""
    before = td.clone()
    yield
    assert set(td.keys(True, True)) == set(before.keys(True, True))
    assert (td == before).all(), "the loss modified its input"


def with_latent(loss, key="latent"):
    """``loss`` set to read precomputed latents from ``key`` (they are opt-in)."""
    loss.set_keys(latent=key)
    return loss
