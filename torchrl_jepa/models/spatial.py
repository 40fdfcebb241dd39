"""A spatial world model (PLDM's shape): a latent *map* ``[C, h, w]`` seen as a flat vector.

:class:`SpatialEncoder` is fully convolutional: a 64x64 frame becomes a ``map_channels x
map_size x map_size`` feature map (default 16 x 16 x 16 = 4096 numbers), returned flattened as
``z [..., D]`` with ``D = map_channels * map_size**2``. :class:`SpatialPredictor` reshapes ``z``
to the map, appends the action as constant channels and predicts the map's increment with three
3x3 convolutions. With ``layout_grid`` the map also carries the frame's *layout channel* (the
Wall's walls) as fixed channels: each cell holds its ``layout_grid x layout_grid`` grid of wall
fractions, which the predictor reads and passes on unchanged (``static_channels``), so the layout
that decides a step at the wall is in its input exactly, not only as far as the learned channels
keep it. Both keep the flat interface of :class:`~torchrl_jepa.models.StateEncoder` and
:class:`~torchrl_jepa.models.Predictor`, so the losses, VCReg, ``LatentGoalEnv`` and MPPI work on
the flat view unchanged. :class:`SpatialHead` maps the map to a small flat vector on which a value
distance is measured (``MappedDistance(SpatialHead(...), distance)``), since a Euclidean or IQE
distance over 4096 map entries is not what L_VF should shape.

Example:
    >>> enc = SpatialEncoder(in_channels=2, map_size=16)
    >>> pred = SpatialPredictor(enc.latent_shape, action_dim=2)
    >>> z = enc(torch.randint(0, 256, (4, 2, 64, 64), dtype=torch.uint8))
    >>> z.shape, pred(z, torch.zeros(4, 2)).shape
    (torch.Size([4, 4096]), torch.Size([4, 4096]))
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from torchrl_jepa.models.encoders import ENCODER_SIZES, ResBlock, StateEncoder, check_conv_args
from torchrl_jepa.models.predictor import Predictor, check_action

__all__ = ["SPATIAL_MAP_SIZES", "SpatialEncoder", "SpatialHead", "SpatialPredictor"]

#: The map sizes a 64x64 frame can be encoded to (the stem halves it, each block halves it again).
SPATIAL_MAP_SIZES = (8, 16)


def _check_latent_shape(latent_shape: Sequence[int]) -> tuple[int, int, int]:
    shape = tuple(int(s) for s in latent_shape)
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"latent_shape must be 3 positive ints (C, h, w), got {latent_shape}")
    return shape  # type: ignore[return-value]


def _check_flat(name: str, z: torch.Tensor, shape: tuple[int, int, int]) -> None:
    dim = math.prod(shape)
    if z.ndim < 1 or z.shape[-1] != dim:
        got = f"[..., {z.shape[-1]}]" if z.ndim else "a 0-d tensor"
        raise ValueError(
            f"{name} must have shape [..., {dim}] (a flattened {shape[0]}x{shape[1]}x{shape[2]}"
            f" map), got {got}"
        )


class SpatialEncoder(nn.Module):
    """Fully convolutional state encoder ``E(pixels[, proprio]) -> z`` (a flattened map).

    Architecture: stem conv3x3/2 (C -> w_0)-BN-ReLU, then ``n`` stride-2 ``ResBlock`` (to
    ``image_size / map_size``: one block for 16x16, two for 8x8, widths ``w_1 .. w_n``), one
    stride-1 ``ResBlock`` at the map's size, and a 1x1 conv to ``map_channels``. Nothing follows
    the 1x1 conv (the latent scale stays free, as in ``StateEncoder``).

    Args:
        in_channels: image channels C.
        widths: the conv widths, stem first (``ENCODER_SIZES[size]``: its first ``n + 1`` are
            used; the last one again if it has fewer).
        map_channels: channels of the latent map.
        map_size: height = width of the latent map (``image_size / 2**k``, ``k >= 1``).
        proprio_dim: size of the proprioceptive input (the Maze velocity, 2); 0 for none. It is
            tiled over the map as ``proprio_dim`` constant channels and concatenated with the
            features before the last ``ResBlock``, so it reaches every map cell through a
            nonlinearity.
        layout_channel: the image channel that holds only the layout (the Wall's walls, 1), or
            None. Needed by ``layout_grid``.
        layout_grid: 0 (off), or g: ``g * g`` fixed channels appended to the learned ones, the
            layout channel average-pooled to a ``map_size * g`` square (fractions in [0, 1])
            and each cell's ``g x g`` block moved to channels (``pixel_unshuffle``); not learned.
        image_size, pixel_mean, pixel_std, channels_last: as in ``StateEncoder``.

    Shapes:
        ``pixels: uint8 or float in [0, 255], [..., C, H, W]``, ``proprio: float [..., P]``
        -> ``z: float32 [..., D]`` with ``D = latent_dim = (map_channels + layout_grid**2) *
        map_size**2`` (the map ``latent_shape`` flattened C-major, the layout channels last). Pixel contract
        and errors as in ``StateEncoder``.

    Example:
        >>> enc = SpatialEncoder(in_channels=3, proprio_dim=2, map_size=8)
        >>> pixels = torch.randint(0, 256, (4, 17, 3, 64, 64), dtype=torch.uint8)
        >>> enc(pixels, torch.zeros(4, 17, 2)).shape
        torch.Size([4, 17, 1024])
    """

    # the pixel / proprio checks and channel statistics of StateEncoder (same attributes)
    _channel_stats = StateEncoder._channel_stats
    _check_pixels = StateEncoder._check_pixels
    _check_proprio = StateEncoder._check_proprio

    def __init__(
        self,
        in_channels: int = 2,
        widths: Sequence[int] = ENCODER_SIZES["small"],
        map_channels: int = 16,
        map_size: int = 16,
        proprio_dim: int = 0,
        image_size: int = 64,
        pixel_mean: Sequence[float] | None = None,
        pixel_std: Sequence[float] | None = None,
        channels_last: bool = True,
        layout_channel: int | None = None,
        layout_grid: int = 0,
    ) -> None:
        super().__init__()
        widths = check_conv_args(in_channels, widths, proprio_dim)
        if map_channels < 1:
            raise ValueError(f"map_channels must be >= 1, got {map_channels}")
        ratio = image_size // map_size if map_size >= 1 else 0
        if map_size < 1 or ratio * map_size != image_size or ratio < 2 or ratio & (ratio - 1):
            raise ValueError(
                f"map_size must be image_size ({image_size}) / 2**k with k >= 1 (e.g. "
                f"{image_size // 4} or {image_size // 8}), got {map_size}"
            )
        _check_layout_args(in_channels, layout_channel, layout_grid, ratio)
        blocks = ratio.bit_length() - 2  # stride-2 ResBlocks after the stem
        widths = widths[: blocks + 1] + (widths[-1],) * max(0, blocks + 1 - len(widths))
        self.in_channels = in_channels
        self.widths = widths
        self.map_channels = map_channels
        self.map_size = map_size
        self.layout_channel = layout_channel
        self.layout_grid = layout_grid
        self.layout_channels = layout_grid**2  # the fixed channels, last in the map
        self.latent_shape = (map_channels + self.layout_channels, map_size, map_size)
        self.latent_dim = math.prod(self.latent_shape)
        self.out_dim = self.latent_dim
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
        self.mix = ResBlock(widths[-1] + proprio_dim, widths[-1])
        self.head = nn.Conv2d(widths[-1], map_channels, 1)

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

        h = self.blocks(self.stem(x))
        if proprio is not None:
            p = proprio.reshape(-1, self.proprio_dim, 1, 1).to(h.dtype)
            h = torch.cat([h, p.expand(-1, -1, *h.shape[-2:])], dim=1)
        z = self.head(self.mix(h)).float()
        if self.layout_grid:
            z = torch.cat([z, self.layout_map(pixels.reshape(-1, *pixels.shape[-3:]))], dim=1)
        return z.reshape(*batch_shape, self.latent_dim)

    def layout_map(self, pixels: torch.Tensor) -> torch.Tensor:
        """The fixed layout channels: ``pixels [N, C, H, W]`` -> ``float32 [N, g*g, m, m]``, the
        layout channel's wall fraction over each ``(H / (m g))``-pixel square, cell by cell."""
        walls = pixels[:, self.layout_channel : self.layout_channel + 1].float() / 255.0
        kernel = self.image_size // (self.map_size * self.layout_grid)
        if kernel > 1:
            walls = F.avg_pool2d(walls, kernel)
        return F.pixel_unshuffle(walls, self.layout_grid)


def _check_layout_args(
    in_channels: int, layout_channel: int | None, layout_grid: int, ratio: int
) -> None:
    if layout_grid == 0:
        return
    if layout_grid < 0 or layout_grid & (layout_grid - 1) or layout_grid > ratio:
        raise ValueError(
            f"layout_grid must be 0 or a power of 2 up to image_size / map_size ({ratio}), got"
            f" {layout_grid}"
        )
    if layout_channel is None or not 0 <= layout_channel < in_channels:
        raise ValueError(
            f"layout_grid={layout_grid} needs layout_channel, the image channel of the layout in"
            f" [0, {in_channels}), got {layout_channel}"
        )


class SpatialPredictor(nn.Module):
    """Convolutional latent dynamics ``P(z [..., D], a [..., A]) -> z_next [..., D]`` (float32).

    ``z`` is reshaped to its map ``[C, h, w]``, the action is appended as ``A`` constant
    channels, and ``layers`` 3x3 convolutions (``C + A -> hidden -> ... -> hidden -> C``, ReLU
    between; three by default) predict the increment: ``z_next = z + conv(z, a)``
    (``residual=True``) or ``conv(z, a)``.

    Args:
        latent_shape: the map ``(C, h, w)`` (``SpatialEncoder.latent_shape``).
        action_dim: size A of the raw action.
        hidden_channels: width of the hidden conv layers.
        residual: predict the increment (default) instead of the next map.
        layers: the number of convolutions (>= 2).
        static_channels: the map's last channels that a step never changes
            (``SpatialEncoder.layout_channels``; 0: none).
        channels_last: run the convolutions on channels-last maps, oneDNN's faster layout on
            CPU (one AVX2 core, ``benchmarks/bench_spatial_planning.py --memory-format``: an MPPI
            replan of 10 problems 1.30x / 1.65x faster with 32 / 64 hidden channels, of one
            problem 1.15-1.3x); the weights and the flat ``z`` keep their layout, so
            checkpoints do not depend on it.

    Same interface as :class:`~torchrl_jepa.models.Predictor`: ``latent_dim``, ``action_dim``,
    ``residual``, ``forward(z, a)`` over any leading dims and ``rollout(z0, actions)``.

    Example:
        >>> pred = SpatialPredictor((16, 16, 16), action_dim=2)
        >>> z, a = torch.randn(8, 4096), torch.randn(8, 5, 2)
        >>> pred(z, a[:, 0]).shape, pred.rollout(z, a).shape
        (torch.Size([8, 4096]), torch.Size([8, 5, 4096]))
    """

    def __init__(
        self,
        latent_shape: Sequence[int] = (16, 16, 16),
        action_dim: int = 2,
        hidden_channels: int = 32,
        residual: bool = True,
        layers: int = 3,
        channels_last: bool = True,
        static_channels: int = 0,
    ) -> None:
        super().__init__()
        self.latent_shape = _check_latent_shape(latent_shape)
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if hidden_channels < 1:
            raise ValueError(f"hidden_channels must be >= 1, got {hidden_channels}")
        if layers < 2:
            raise ValueError(f"layers must be >= 2, got {layers}")
        c = self.latent_shape[0]
        if not 0 <= static_channels < c:
            raise ValueError(
                f"static_channels must lie in [0, {c}) (the map's channels), got {static_channels}"
            )
        self.static_channels = static_channels
        self.latent_dim = math.prod(self.latent_shape)
        self.action_dim = action_dim
        self.hidden_channels = hidden_channels
        self.residual = residual
        self.channels_last = channels_last
        widths = [c + action_dim] + [hidden_channels] * (layers - 1) + [c - static_channels]
        modules: list[nn.Module] = []
        for cin, cout in zip(widths[:-1], widths[1:], strict=True):
            modules += [nn.Conv2d(cin, cout, 3, 1, 1), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*modules[:-1])  # no ReLU after the last convolution

    def _check(self, z: torch.Tensor, action: torch.Tensor) -> None:
        _check_flat("z", z, self.latent_shape)
        check_action(z, action, self.action_dim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One step: ``z [..., D]``, ``action [..., A]`` -> ``z_next float32 [..., D]``."""
        self._check(z, action)
        dtype = self.net[0].weight.dtype
        c, h, w = self.latent_shape
        x = z.reshape(-1, c, h, w).to(dtype)
        a = action.reshape(-1, self.action_dim, 1, 1).to(dtype).expand(-1, -1, h, w)
        x = torch.cat([x, a], dim=1)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        out = self.net(x).float().reshape(*z.shape[:-1], -1)  # the dynamic channels, flat
        moving = z[..., : out.shape[-1]].float()
        if self.residual:
            out = moving + out
        if self.static_channels:
            out = torch.cat([out, z[..., out.shape[-1] :].float()], dim=-1)
        return out

    #: open-loop rollout ``z0 [..., D]``, ``actions [..., T, A]`` -> ``[..., T, D]`` (Predictor's)
    rollout = Predictor.rollout


class SpatialHead(nn.Module):
    """A small head over the map, ``h(z [..., D]) -> [..., out_dim]``: conv3x3/2 (C -> C)-ReLU,
    flatten, Linear to ``out_dim``. The value distance of the spatial model is measured on it
    (``MappedDistance(head, distance)``); no normalisation layer, so it behaves the same in
    train and eval mode.

    Args:
        latent_shape: the map ``(C, h, w)``.
        out_dim: size of the flat output (``model.spatial_head_dim``).
    """

    def __init__(self, latent_shape: Sequence[int] = (16, 16, 16), out_dim: int = 512) -> None:
        super().__init__()
        self.latent_shape = _check_latent_shape(latent_shape)
        if out_dim < 1:
            raise ValueError(f"out_dim must be >= 1, got {out_dim}")
        c, h, w = self.latent_shape
        self.latent_dim = math.prod(self.latent_shape)
        self.out_dim = out_dim
        self.conv = nn.Conv2d(c, c, 3, 2, 1)
        self.linear = nn.Linear(c * ((h - 1) // 2 + 1) * ((w - 1) // 2 + 1), out_dim)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """``z [..., D]`` -> ``[..., out_dim]`` (in the dtype of the weights, or autocast's)."""
        _check_flat("z", z, self.latent_shape)
        x = z.reshape(-1, *self.latent_shape).to(self.conv.weight.dtype)
        out = self.linear(torch.relu(self.conv(x)).flatten(1))
        return out.reshape(*z.shape[:-1], self.out_dim)
