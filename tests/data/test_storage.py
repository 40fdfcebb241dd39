"""FrameStorage / gather: the same windows as TensorStorage's advanced indexing, gathered with
``index_select``."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import ImmutableDatasetWriter, SliceSampler, TensorDictReplayBuffer, TensorStorage

from torchrl_jepa.data.storage import FrameStorage, gather


def _data(n=30):
    return TensorDict(
        {
            "pixels": torch.randint(0, 256, (n, 2, 4, 4), dtype=torch.uint8),
            "action": torch.randn(n, 2),
            "episode": torch.arange(n) // 10,
            ("next", "done"): (torch.arange(n) % 10 == 9)[:, None],
        },
        [n],
    )


@pytest.mark.parametrize("dtype", [torch.int64, torch.int32])
@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 2, 2)])
def test_gather_is_advanced_indexing(dtype, shape):
    data = _data()
    index = torch.randint(0, 30, shape, dtype=dtype)
    out = gather(data, index)
    assert out.batch_size == torch.Size(shape)
    expected = data[index.long()]
    assert set(out.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert torch.equal(out[key], expected[key]), key
        assert out[key].dtype == expected[key].dtype


def test_gather_counts_negative_indices_from_the_end_and_refuses_out_of_range():
    data = _data()
    index = torch.tensor([[-1, 0], [-30, 29]])
    assert torch.equal(gather(data, index)["pixels"], data[index]["pixels"])
    with pytest.raises(IndexError):
        gather(data, torch.tensor([30]))


def test_gather_leaves_other_indices_to_tensordict():
    data = _data()
    assert torch.equal(gather(data, torch.tensor(3))["action"], data[3]["action"])
    mask = torch.arange(30) % 3 == 0
    assert torch.equal(gather(data, mask)["pixels"], data[mask]["pixels"])


def _buffer(storage_cls, data, seed):
    return TensorDictReplayBuffer(
        storage=storage_cls(data),
        sampler=SliceSampler(
            slice_len=4, end_key=("next", "done"), strict_length=True, output_layout="batch_time"
        ),
        writer=ImmutableDatasetWriter(),
        batch_size=6 * 4,
        generator=torch.Generator().manual_seed(seed),
    )


def test_frame_storage_samples_the_windows_of_tensor_storage():
    data = _data()
    fast, reference = _buffer(FrameStorage, data, 0), _buffer(TensorStorage, data, 0)
    for _ in range(3):
        a, b = fast.sample(), reference.sample()
        assert a.batch_size == b.batch_size == torch.Size([6, 4])
        for key in b.keys(True, True):
            assert torch.equal(a[key], b[key]), key
    # slices and single items still work
    assert torch.equal(fast.storage[2:5]["action"], data[2:5]["action"])
    assert torch.equal(fast.storage[4]["pixels"], data[4]["pixels"])


def test_the_dataset_buffer_gathers_with_index_select(tiny_wb, monkeypatch):
    """The offline dataset's buffer (and its trajectory goals) never index frames with advanced
    indexing: every window comes from ``index_select``."""
    rb = tiny_wb.replay_buffer(4, 5, generator=torch.Generator().manual_seed(0))
    rb.append_transform(tiny_wb.trajectory_goals(0.9, generator=torch.Generator().manual_seed(1)))
    assert isinstance(rb.storage, FrameStorage)
    calls = []
    original = torch.Tensor.index_select
    monkeypatch.setattr(
        torch.Tensor,
        "index_select",
        lambda self, *a, **k: calls.append(self.dtype) or original(self, *a, **k),
    )
    batch = rb.sample()
    assert calls.count(torch.uint8) == 2  # the window's frames and its goals' frames
    assert batch["pixels"].shape == batch["goal", "pixels"].shape == (4, 5, 2, 64, 64)
