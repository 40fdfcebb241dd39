"""Latent distances for value functions V(s, g) = -d(E(s), E(g)).

Argument order is always ``d(x=from/state, y=to/goal)``. All distances

* broadcast over leading dims and reduce the last (feature) dim: ``x: [..., D], y: [..., D] -> [...]``;
* compute in at least float32 (bf16/fp16 inputs are cast up, float64 stays float64);
* are exactly 0 at ``x == y`` with a finite gradient there;
* offer ``pairwise(x [N, D], y [M, D], chunk_size=None) -> [N, M]`` (cdist-like, exact, chunked over y).

Distances:

* :class:`EuclideanDistance`: ``||x - y||_2`` (HILP-style VF).
* :class:`SquaredDistance`: ``||x - y||_2^2`` (JEPA MSE-style planning cost).
* :class:`IQE`: Interval Quasimetric Embedding (Wang & Isola, 2022), an asymmetric quasimetric (VF_quasi).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = [
    "DISTANCE_NAMES",
    "IQE_REDUCTIONS",
    "EuclideanDistance",
    "IQE",
    "MappedDistance",
    "SquaredDistance",
    "make_distance",
]

IQE_REDUCTIONS = ("maxmean", "sum", "mean", "max")
DISTANCE_NAMES = ("euclidean", "squared", "iqe")


def _compute_dtype(x: Tensor, y: Tensor) -> torch.dtype:
    """Promote to at least float32: bf16/fp16/int -> float32, float64 stays float64."""
    dtype = torch.promote_types(x.dtype, y.dtype)
    if not dtype.is_floating_point or torch.finfo(dtype).bits < 32:
        return torch.float32
    return dtype


def _prepare(x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """Validate shapes and cast ``x: [..., D]``, ``y: [..., D]`` to the compute dtype."""
    if x.ndim == 0 or y.ndim == 0:
        raise ValueError(
            f"distance inputs need a feature dim, got shapes {tuple(x.shape)} and {tuple(y.shape)}"
        )
    if x.shape[-1] != y.shape[-1]:
        raise ValueError(
            f"last dims of x and y must match, got x {tuple(x.shape)} and y {tuple(y.shape)}"
        )
    try:
        torch.broadcast_shapes(x.shape, y.shape)
    except RuntimeError as err:
        raise ValueError(
            f"leading dims of x {tuple(x.shape)} and y {tuple(y.shape)} do not broadcast"
        ) from err
    dtype = _compute_dtype(x, y)
    return x.to(dtype), y.to(dtype)


class _Distance(nn.Module):
    """Base class: ``forward`` broadcasts, ``pairwise`` builds an [N, M] matrix from it."""

    def pairwise(self, x: Tensor, y: Tensor, chunk_size: int | None = None) -> Tensor:
        """All-pairs distances ``d(x_n, y_m)``.

        Args:
            x: float [N, D], "from" points (states).
            y: float [M, D], "to" points (goals).
            chunk_size: if set, process at most this many ``y`` rows at a time to bound memory.

        Returns:
            float [N, M] (at least float32).
        """
        if x.ndim != 2 or y.ndim != 2:
            raise ValueError(
                f"pairwise expects x [N, D] and y [M, D], got {tuple(x.shape)} and {tuple(y.shape)}"
            )
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int or None, got {chunk_size}")
        if chunk_size is None or chunk_size >= y.shape[0]:
            return self(x[:, None, :], y[None, :, :])
        chunks = [self(x[:, None, :], yc[None, :, :]) for yc in torch.split(y, chunk_size, dim=0)]
        return torch.cat(chunks, dim=1)


class EuclideanDistance(_Distance):
    """Euclidean distance ``||x - y||_2``, exactly 0 with zero gradient at ``x == y``."""

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """x: float [..., D], y: float [..., D] (broadcastable) -> float [...] (>= float32)."""
        x, y = _prepare(x, y)
        sq = (x - y).pow(2).sum(-1)
        nonzero = sq != 0  # NaN compares unequal, so NaN inputs propagate instead of giving 0
        # Double where: sqrt never sees 0, so its NaN/inf gradient never enters the graph.
        safe = torch.where(nonzero, sq, torch.ones_like(sq))
        return torch.where(nonzero, safe.sqrt(), torch.zeros_like(sq))


class SquaredDistance(_Distance):
    """Squared Euclidean distance ``sum((x - y) ** 2)`` (MSE-style planning cost)."""

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """x: float [..., D], y: float [..., D] (broadcastable) -> float [...] (>= float32)."""
        x, y = _prepare(x, y)
        return (x - y).pow(2).sum(-1)


def _union_sweep(x: Tensor, y: Tensor) -> Tensor:
    """Union length of the intervals ``[x_j, max(x_j, y_j)]``: x, y [..., k] -> [...].

    Sort-based sweep line over the 2k endpoints: the reference the tests and benchmarks
    compare :func:`_union_ends` with.
    """
    w = (x < y).to(x.dtype)  # starts weigh +1, ends -1 for non-empty intervals, else 0
    points = torch.cat([x, y], dim=-1)  # [..., 2k]
    weights = torch.cat([w, -w], dim=-1)
    sorted_points, order = torch.sort(points, dim=-1)
    # Coverage count on each gap between consecutive sorted endpoints. Within a tie the order
    # is arbitrary, but the gaps there are 0 and the count after the tie is exact.
    coverage = torch.cumsum(torch.gather(weights, -1, order), dim=-1)[..., :-1]
    gaps = sorted_points[..., 1:] - sorted_points[..., :-1]
    return (gaps * (coverage > 0.5).to(gaps.dtype)).sum(-1)


def _union_ends(x: Tensor, y: Tensor) -> Tensor:
    """Same as :func:`_union_sweep`, sorting only the ends: x [..., k], y broadcastable -> [...].

    With the intervals in order of decreasing end ``y_(1) >= y_(2) >= ...``, every earlier
    interval reaches past ``y_(j)``, so below ``y_(j)`` their union is the single interval
    ``[m_j, y_(j)]`` with ``m_j = min_{i<j} x_(i)`` and interval ``j`` adds
    ``relu(min(y_(j), m_j) - x_(j))`` (0 for an empty interval, whose ``x`` then never lowers
    ``min(y, m)`` later). Only ``y`` is sorted, *before* broadcasting: one sort per goal serves
    every state it is compared with (all planning candidates and horizon steps, all windows of
    a training batch). Differentiable; without autograd it runs in place.
    """
    ends, order = torch.sort(y, dim=-1, descending=True)
    shape = torch.broadcast_shapes(x.shape, y.shape)
    starts = torch.gather(x.expand(shape), -1, order.expand(shape)).movedim(-1, 0)
    ends = ends.movedim(-1, 0)
    if torch.is_grad_enabled() and (x.requires_grad or y.requires_grad):
        total, low = torch.relu(ends[0] - starts[0]), starts[0]
        for s_j, e_j in zip(starts[1:], ends[1:], strict=True):
            total = total + torch.relu(torch.minimum(e_j, low) - s_j)
            low = torch.minimum(low, s_j)
        return total
    starts, ends = starts.contiguous(), ends.contiguous()
    total = torch.relu(ends[0] - starts[0])  # starts are [k, *shape[:-1]]: so is total
    low, gain = starts[0].clone(), torch.empty_like(total)
    for s_j, e_j in zip(starts[1:], ends[1:], strict=True):
        torch.minimum(e_j, low, out=gain)
        total.add_(gain.sub_(s_j).relu_())
        torch.minimum(low, s_j, out=low)
    return total


class IQE(_Distance):
    """Interval Quasimetric Embedding (Wang & Isola, 2022).

    Inputs of size ``D = num_components * dim_per_component`` are reshaped to ``[K, k]``.
    Component ``i`` is the length of the union of intervals ``[x_ij, max(x_ij, y_ij)]`` over
    ``j`` (only coordinates with ``x_ij < y_ij`` contribute), computed exactly by sorting the
    intervals by their ends ``y`` only, before ``y`` is broadcast against ``x`` (so a goal shared
    by many states is sorted once). ``d(x, x) = 0``, ``d >= 0``, the triangle inequality holds
    for any parameters, and ``d(x, y) = 0`` whenever ``x >= y`` coordinate-wise
    (pseudo-quasimetric).

    Reductions over components ``d_i``:

    * ``"maxmean"``: ``d = (1 - a) * mean_i d_i + a * max_i d_i`` with ``a = sigmoid(raw_alpha)``,
      ``raw_alpha`` a learnable scalar. ``a`` is the weight on the **max** (torchqmet
      convention; ``alpha_init=-1`` gives a ~= 0.269, ``alpha_init=0`` gives OGBench's 0.5/0.5).
    * ``"sum"``, ``"mean"``, ``"max"``: no parameters.

    Always computed in at least float32 (the sort is unreliable in bf16/fp16).

    Args:
        num_components: K, number of components.
        dim_per_component: k, coordinates per component.
        reduction: one of ``"maxmean"``, ``"sum"``, ``"mean"``, ``"max"``.
        alpha_init: initial ``raw_alpha`` (pre-sigmoid) for ``"maxmean"``; ignored otherwise.
    """

    def __init__(
        self,
        num_components: int = 64,
        dim_per_component: int = 8,
        reduction: str = "maxmean",
        alpha_init: float = -1.0,
    ) -> None:
        super().__init__()
        if num_components < 1 or dim_per_component < 1:
            raise ValueError(
                f"num_components and dim_per_component must be >= 1, "
                f"got {num_components} and {dim_per_component}"
            )
        if reduction not in IQE_REDUCTIONS:
            raise ValueError(
                f"unknown IQE reduction {reduction!r}; valid reductions: {', '.join(IQE_REDUCTIONS)}"
            )
        self.num_components = int(num_components)
        self.dim_per_component = int(dim_per_component)
        self.reduction = reduction
        if reduction == "maxmean":
            self.raw_alpha = nn.Parameter(torch.tensor(float(alpha_init)))
        else:
            self.register_parameter("raw_alpha", None)

    @property
    def input_dim(self) -> int:
        """Expected last-dim size ``num_components * dim_per_component``."""
        return self.num_components * self.dim_per_component

    @property
    def alpha(self) -> Tensor | None:
        """Weight on the max for ``"maxmean"`` (``sigmoid(raw_alpha)``), else None."""
        return None if self.raw_alpha is None else torch.sigmoid(self.raw_alpha)

    def extra_repr(self) -> str:
        return (
            f"num_components={self.num_components}, dim_per_component={self.dim_per_component}, "
            f"reduction={self.reduction!r}"
        )

    def components(self, x: Tensor, y: Tensor) -> Tensor:
        """Per-component union lengths.

        Args:
            x: float [..., K*k], "from" points.
            y: float [..., K*k], "to" points (broadcastable with x).

        Returns:
            float [..., K] (at least float32), each entry >= 0.
        """
        x, y = _prepare(x, y)
        if x.shape[-1] != self.input_dim:
            raise ValueError(
                f"IQE expects input size num_components*dim_per_component = "
                f"{self.num_components}*{self.dim_per_component} = {self.input_dim}, "
                f"got {x.shape[-1]}"
            )
        comp = (self.num_components, self.dim_per_component)
        return _union_ends(x.reshape(*x.shape[:-1], *comp), y.reshape(*y.shape[:-1], *comp))

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """x: float [..., K*k], y: float [..., K*k] (broadcastable) -> float [...] (>= float32)."""
        comps = self.components(x, y)
        if self.reduction == "sum":
            return comps.sum(-1)
        if self.reduction == "mean":
            return comps.mean(-1)
        if self.reduction == "max":
            return comps.amax(-1)
        alpha = torch.sigmoid(self.raw_alpha.to(comps.dtype))
        return torch.lerp(comps.mean(-1), comps.amax(-1), alpha)


class MappedDistance(_Distance):
    """``d(h(x), h(y))``: a distance measured after a learned map ``h`` (the ``two_level``
    approach: prediction latents mapped into the planning space).

    Args:
        latent_map: h, ``[..., D_1] -> [..., D_2]``.
        distance: d on ``[..., D_2]``.
    """

    def __init__(self, latent_map: nn.Module, distance: nn.Module) -> None:
        super().__init__()
        self.latent_map = latent_map
        self.distance = distance

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        """x: [..., D_1], y: [..., D_1] (broadcastable) -> [...]."""
        return self.distance(self.latent_map(x), self.latent_map(y))


def make_distance(name: str, latent_dim: int, **kwargs) -> nn.Module:
    """Build a distance by name for latents of size ``latent_dim``.

    Args:
        name: ``"euclidean"``, ``"squared"`` or ``"iqe"``.
        latent_dim: size D of the latents the distance is applied to.
        **kwargs: for ``"iqe"``, :class:`IQE` arguments. ``dim_per_component`` defaults to 8
            (or to ``latent_dim // num_components`` when only ``num_components`` is given) and
            ``num_components`` to ``latent_dim // dim_per_component``; their product must equal
            ``latent_dim``. No kwargs are accepted for the other distances.

    Returns:
        The distance module, ``d(x [..., D], y [..., D]) -> [...]``.
    """
    key = name.lower()
    if key not in DISTANCE_NAMES:
        raise ValueError(f"unknown distance {name!r}; valid names: {', '.join(DISTANCE_NAMES)}")
    if key in ("euclidean", "squared"):
        if kwargs:
            raise ValueError(f"distance {name!r} takes no options, got {sorted(kwargs)}")
        return EuclideanDistance() if key == "euclidean" else SquaredDistance()
    num_components = kwargs.pop("num_components", None)
    dim_per_component = kwargs.pop("dim_per_component", None)
    if dim_per_component is None:
        dim_per_component = 8 if num_components is None else max(latent_dim // num_components, 1)
    if num_components is None:
        num_components = latent_dim // dim_per_component
    num_components, dim_per_component = int(num_components), int(dim_per_component)
    if num_components < 1 or dim_per_component < 1:
        raise ValueError(
            f"num_components and dim_per_component must be >= 1, got {num_components} and "
            f"{dim_per_component} for latent_dim {latent_dim}"
        )
    if num_components * dim_per_component != latent_dim:
        raise ValueError(
            f"IQE needs num_components*dim_per_component == latent_dim, got "
            f"{num_components}*{dim_per_component} = {num_components * dim_per_component} "
            f"!= {latent_dim}"
        )
    return IQE(num_components=num_components, dim_per_component=dim_per_component, **kwargs)
