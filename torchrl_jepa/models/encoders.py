"""Convolutional + residual state encoder E(s) -> z, with optional proprioceptive input.

The paper uses "a simple architecture combining convolutions and residual connections" with flat
512-d representations and 2.2M parameters. Two sizes are provided (see ``ENCODER_SIZES``):

- ``"big"`` (default): stem conv3x3/2 C->32, then ResBlock(32->64), (64->128), (128->176), each
  stride 2, so a 64x64 frame becomes 176x4x4 = 2816 features, then ``Linear(2816, 512)``:
  2,235,936 parameters for 2 channels (2,236,224 for 3).
- ``"small"``: stem C->16, ResBlock(16->32), (32->64), (64->32), 32x4x4 = 512 features,
  ``Linear(512, 512)``: 365,120 parameters for 2 channels.

Images arrive as uint8 (or float already in [0, 255]) and are converted inside the model
(``/255``, then per-channel ``(x - mean) / std``); other inputs raise (see
:func:`torchrl_jepa.checks.check_pixels`). Nothing follows the final Linear: value distances
``-||E(s) - E(g)||`` need the latent scale to be free.

For CPU training, ``torch.autocast("cpu", dtype=torch.bfloat16)`` together with channels_last
memory format is about 3x faster than fp32 (see the CPU budget notes); the encoder converts its
conv input to channels_last by default and always returns float32.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_jepa.checks import check_pixels

__all__ = [
    "ENCODER_SIZES",
    "ResBlock",
    "StateEncoder",
    "count_parameters",
    "encoder_module",
    "make_encoder",
]

#: Conv widths (stem, then one stride-2 residual block per remaining width) per encoder size.
ENCODER_SIZES: dict[str, tuple[int, ...]] = {
    "big": (32, 64, 128, 176),
    "small": (16, 32, 64, 32),
    "tiny": (8, 16, 16, 16),  # smoke runs and tests
}


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of scalar parameters of ``module`` (only those with ``requires_grad`` if asked)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def _conv_out(size: int, stride: int) -> int:
    # kernel 3, padding 1 (and kernel 1, padding 0) give the same output size
    return (size - 1) // stride + 1


def check_conv_args(in_channels: int, widths: Sequence[int], proprio_dim: int) -> tuple[int, ...]:
    """Validate a conv encoder's input channels, widths and proprio size; the widths as ints."""
    widths = tuple(int(w) for w in widths)
    if in_channels < 1:
        raise ValueError(f"in_channels must be >= 1, got {in_channels}")
    if len(widths) < 1 or min(widths) < 1:
        raise ValueError(f"widths must be a non-empty sequence of positive ints, got {widths}")
    if proprio_dim < 0:
        raise ValueError(f"proprio_dim must be >= 0, got {proprio_dim}")
    return widths


class ResBlock(nn.Module):
    """conv3x3(stride)-BN-ReLU-conv3x3-BN plus a shortcut, then ReLU; bias-free convs.

    The shortcut is the identity when the shape is unchanged, else conv1x1(stride)-BN.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        if stride != 1 or in_channels != out_channels:
            self.shortcut: nn.Module = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, 0, bias=False),
                nn.BatchNorm2d(out_channels),
            )
        else:
            self.shortcut = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


class StateEncoder(nn.Module):
    """State encoder ``E(pixels[, proprio]) -> z``.

    Args:
        in_channels: image channels C.
        widths: stem width, then one stride-2 ``ResBlock`` per remaining width.
        latent_dim: size D of the flat representation.
        proprio_dim: size of the proprioceptive input (the Maze velocity, 2); 0 for none. It is
            concatenated with the flat conv features before the final Linear.
        image_size: height = width H of the input frames.
        pixel_mean, pixel_std: per-channel statistics of ``pixels / 255`` (defaults 0 and 1).
        channels_last: convert the conv input to ``torch.channels_last`` (faster on CPU).

    Shapes:
        ``pixels: uint8 or float in [0, 255], [..., C, H, W]``, ``proprio: float [..., P]``
        -> ``z: float32 [..., D]``; any number of leading batch dims.

    Pixel contract (:func:`torchrl_jepa.checks.check_pixels`): uint8 frames are taken as they
    are (no check pass); float frames must be finite and in [0, 255], and not look like [0, 1]
    floats (max <= 1 while not all zero: multiply them by 255); other integer dtypes raise a
    ``TypeError`` (convert with ``.to(torch.uint8)`` after checking the range). Violations raise
    ``ValueError`` / ``TypeError`` naming the problem.

    Example:
        >>> enc = StateEncoder(in_channels=2, proprio_dim=2)
        >>> pixels = torch.randint(0, 256, (4, 17, 2, 64, 64), dtype=torch.uint8)
        >>> enc(pixels, torch.zeros(4, 17, 2)).shape
        torch.Size([4, 17, 512])
    """

    def __init__(
        self,
        in_channels: int = 2,
        widths: Sequence[int] = ENCODER_SIZES["big"],
        latent_dim: int = 512,
        proprio_dim: int = 0,
        image_size: int = 64,
        pixel_mean: Sequence[float] | None = None,
        pixel_std: Sequence[float] | None = None,
        channels_last: bool = True,
    ) -> None:
        super().__init__()
        widths = check_conv_args(in_channels, widths, proprio_dim)
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        if image_size < 1:
            raise ValueError(f"image_size must be >= 1, got {image_size}")
        self.in_channels = in_channels
        self.widths = widths
        self.latent_dim = latent_dim
        self.out_dim = latent_dim
        self.proprio_dim = proprio_dim
        self.image_size = image_size
        self.channels_last = channels_last

        mean = self._channel_stats("pixel_mean", pixel_mean, 0.0)
        std = self._channel_stats("pixel_std", pixel_std, 1.0)
        if (std <= 0).any():
            raise ValueError(f"pixel_std must be positive, got {std.tolist()}")
        self.register_buffer("pixel_mean", mean.view(in_channels, 1, 1))
        self.register_buffer("pixel_std", std.view(in_channels, 1, 1))

        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 3, 2, 1, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
        )
        self.blocks = nn.Sequential(
            *(ResBlock(cin, cout, 2) for cin, cout in zip(widths[:-1], widths[1:], strict=True))
        )
        side = image_size
        for _ in range(len(widths)):
            side = _conv_out(side, 2)
        self.feature_shape = (widths[-1], side, side)
        self.flat_dim = widths[-1] * side * side
        self.head = nn.Linear(self.flat_dim + proprio_dim, latent_dim)

    def _channel_stats(
        self, name: str, values: Sequence[float] | None, default: float
    ) -> torch.Tensor:
        if values is None:
            return torch.full((self.in_channels,), default, dtype=torch.float32)
        t = torch.as_tensor(values, dtype=torch.float32).flatten()
        if t.numel() != self.in_channels:
            raise ValueError(
                f"{name} must have {self.in_channels} values (one per channel), got {t.numel()}"
            )
        return t

    @classmethod
    def big(cls, in_channels: int = 2, **kwargs) -> StateEncoder:
        """The paper-size encoder (2.24M parameters for 2x64x64)."""
        return cls(in_channels=in_channels, widths=ENCODER_SIZES["big"], **kwargs)

    @classmethod
    def small(cls, in_channels: int = 2, **kwargs) -> StateEncoder:
        """A 365k-parameter encoder for smoke runs and fast tests."""
        return cls(in_channels=in_channels, widths=ENCODER_SIZES["small"], **kwargs)

    def _check_pixels(self, pixels: torch.Tensor) -> None:
        expected = (self.in_channels, self.image_size, self.image_size)
        if pixels.ndim < 3 or tuple(pixels.shape[-3:]) != expected:
            raise ValueError(
                f"pixels must have shape [..., {', '.join(map(str, expected))}] ([..., C, H, W]), "
                f"got {list(pixels.shape)}"
            )
        check_pixels(pixels)

    def _check_proprio(self, proprio: torch.Tensor | None, batch_shape: torch.Size) -> None:
        if self.proprio_dim == 0:
            if proprio is not None:
                raise ValueError(
                    "proprio was given but the encoder was built with proprio_dim=0; "
                    "build it with proprio_dim=P to fuse a proprioceptive input"
                )
            return
        if proprio is None:
            raise ValueError(
                f"proprio is missing: the encoder was built with proprio_dim={self.proprio_dim} "
                f"and needs proprio of shape [..., {self.proprio_dim}]"
            )
        if tuple(proprio.shape) != (*batch_shape, self.proprio_dim):
            raise ValueError(
                f"proprio must have shape {[*batch_shape, self.proprio_dim]} (pixels' leading "
                f"dims + [{self.proprio_dim}]), got {list(proprio.shape)}"
            )
        if not torch.isfinite(proprio).all():
            raise ValueError("proprio contains NaN or inf values")

    def forward(self, pixels: torch.Tensor, proprio: torch.Tensor | None = None) -> torch.Tensor:
        """Encode ``pixels [..., C, H, W]`` (and ``proprio [..., P]``) into ``z float32 [..., D]``."""
        self._check_pixels(pixels)
        batch_shape = pixels.shape[:-3]
        self._check_proprio(proprio, batch_shape)

        x = pixels.reshape(-1, *pixels.shape[-3:]).float() / 255.0  # never in place: may alias
        x = (x - self.pixel_mean.float()) / self.pixel_std.float()
        x = x.to(self.stem[0].weight.dtype)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)

        h = self.blocks(self.stem(x)).flatten(1)
        if proprio is not None:
            h = torch.cat([h, proprio.reshape(-1, self.proprio_dim).to(h.dtype)], dim=-1)
        z = self.head(h).float()
        return z.reshape(*batch_shape, self.latent_dim)


def make_encoder(
    size: str = "big",
    in_channels: int = 2,
    proprio_dim: int = 0,
    latent_dim: int = 512,
    **kwargs,
) -> StateEncoder:
    """Build a ``StateEncoder`` by size name (``"big"`` or ``"small"``, see ``ENCODER_SIZES``).

    Extra keyword arguments (``image_size``, ``pixel_mean``, ``channels_last``...) are forwarded.
    """
    if size not in ENCODER_SIZES:
        raise ValueError(f"size must be one of {sorted(ENCODER_SIZES)}, got {size!r}")
    return StateEncoder(
        in_channels=in_channels,
        widths=ENCODER_SIZES[size],
        latent_dim=latent_dim,
        proprio_dim=proprio_dim,
        **kwargs,
    )


def encoder_module(
    encoder: StateEncoder,
    in_keys: Sequence = ("pixels",),
    out_key="latent",
) -> TensorDictModule:
    """Wrap ``encoder`` as a ``TensorDictModule`` reading ``in_keys`` and writing ``out_key``.

    ``in_keys`` is ``(pixels_key,)`` or, for an encoder with ``proprio_dim > 0``,
    ``(pixels_key, proprio_key)``, e.g. ``("pixels", "velocity")``.
    """
    in_keys = list(in_keys)
    expected = 2 if getattr(encoder, "proprio_dim", 0) > 0 else 1
    if len(in_keys) != expected:
        raise ValueError(
            f"in_keys must hold {expected} key(s) for an encoder with "
            f"proprio_dim={getattr(encoder, 'proprio_dim', 0)}, got {in_keys}"
        )
    return TensorDictModule(encoder, in_keys=in_keys, out_keys=[out_key])
