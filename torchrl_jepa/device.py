"""Where a run computes: the ``device`` setting, autocast per device, batch transfers.

``resolve_device("auto")`` is CUDA when available, else the CPU. bf16 autocast follows the
device's type (``torch.autocast("cuda" | "cpu", torch.bfloat16)``); on CUDA, float32 matmuls and
convolutions use TF32 (:func:`configure_device`). Data stay on the CPU (memory-mapped datasets,
MuJoCo) and move with :func:`to_device` (pinned memory and a non-blocking copy to CUDA).
"""

from __future__ import annotations

import contextlib
import os
import platform
from typing import Any

import torch
from tensordict import TensorDictBase

__all__ = [
    "DEVICE_HELP",
    "autocast",
    "available_cores",
    "configure_device",
    "bf16_is_fast",
    "cpu_isa",
    "cpu_model",
    "describe_device",
    "machine_record",
    "module_device",
    "resolve_bf16",
    "resolve_device",
    "to_device",
]

DEVICE_HELP = "auto (CUDA when available, else CPU), cpu, cuda or cuda:N"


def resolve_device(spec: str | torch.device = "auto") -> torch.device:
    """The device a ``device`` setting names.

    Raises:
        ValueError: an unknown name, or CUDA asked for where none is available (the message says
            why and what to pass instead).
    """
    if isinstance(spec, torch.device):
        device = spec
    elif not isinstance(spec, str):
        raise ValueError(f"device must be {DEVICE_HELP}, got {spec!r}")
    elif spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        try:
            device = torch.device(spec)
        except RuntimeError:
            raise ValueError(f"device must be {DEVICE_HELP}, got {spec!r}") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be {DEVICE_HELP}, got {spec!r}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = (
                "torch was built without CUDA"
                if torch.version.cuda is None
                else "no GPU is visible"
            )
            raise ValueError(
                f"device {spec!r} was asked for, but CUDA is not available ({why}); pass"
                " device=cpu or device=auto"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(
                f"device {spec!r} was asked for, but only {torch.cuda.device_count()} GPU(s) are"
                " visible"
            )
    return device


def describe_device(device: torch.device) -> str:
    """``"cuda:0 (NVIDIA H100 80GB HBM3)"`` or ``"cpu (AMD EPYC, 2 threads)"`` (for benchmarks)."""
    if device.type == "cuda":
        index = device.index if device.index is not None else torch.cuda.current_device()
        return f"cuda:{index} ({torch.cuda.get_device_name(index)})"
    model = _cpuinfo("model name") or "unknown CPU"
    return f"cpu ({model}, {torch.get_num_threads()} threads)"


def _cpuinfo(field: str) -> str | None:
    """The first ``field`` value of ``/proc/cpuinfo`` (None where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(field):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_flags() -> set[str]:
    """The CPU's feature flags (``/proc/cpuinfo``; empty where it cannot be read)."""
    return set((_cpuinfo("flags") or "").split())


def cpu_isa() -> str:
    """The CPU's widest matrix / vector unit that torch uses: ``"AMX"``, ``"AVX-512 BF16"``,
    ``"AVX-512"``, ``"AVX2"`` or ``"other"`` (the three CPU types of these machines differ 2-3x
    in speed, and in whether bf16 pays)."""
    flags = cpu_flags()
    for isa, flag in (
        ("AMX", "amx_bf16"),
        ("AVX-512 BF16", "avx512_bf16"),
        ("AVX-512", "avx512f"),
        ("AVX2", "avx2"),
    ):
        if flag in flags:
            return isa
    return "other"


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity on Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else what ``platform`` knows)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def machine_record(device: torch.device) -> dict[str, Any]:
    """Where a run computed, for its ``metrics.json``: the device, the CPU model, its ISA
    (:func:`cpu_isa`), the cores available and the torch version; wall-clock times compare
    only between runs of one kind of machine."""
    return {
        "device": describe_device(device),
        "cpu": cpu_model(),
        "isa": cpu_isa(),
        "cores": available_cores(),
        "torch": torch.__version__,
    }


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bf16 autocast beats float32 on ``device``: CUDA GPUs with bf16 support, CPUs with
    bf16 matrix units (AMX or AVX-512 BF16). On AVX2-only CPUs it is emulated, 6-8x slower than
    float32 (``benchmarks/bench_precision.py`` on an AMD EPYC with AVX2 only)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(cpu_flags() & {"amx_bf16", "avx512_bf16"})


def resolve_bf16(value: bool | str, device: torch.device) -> bool:
    """A ``bf16`` setting: ``True``/``False`` as given, ``"auto"``: :func:`bf16_is_fast`."""
    if isinstance(value, bool):
        return value
    if value == "auto":
        return bf16_is_fast(device)
    raise ValueError(f"bf16 must be true, false or auto, got {value!r}")


def module_device(module: torch.nn.Module) -> torch.device:
    """Where ``module``'s parameters live (the CPU for a module without parameters)."""
    param = next(module.parameters(), None)
    return param.device if param is not None else torch.device("cpu")


def configure_device(device: torch.device) -> None:
    """Per-device precision settings: TF32 matmuls and convolutions on CUDA (no-op on CPU)."""
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        torch.backends.cudnn.benchmark = True  # fixed window shapes: pick the fastest kernels


def autocast(device: torch.device | str, bf16: bool) -> contextlib.AbstractContextManager:
    """bf16 autocast on ``device``'s type when ``bf16`` (else a no-op context)."""
    device_type = torch.device(device).type
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16)


def to_device(td: TensorDictBase, device: torch.device) -> TensorDictBase:
    """``td`` on ``device``: unchanged when it is there, else copied (from pinned memory,
    non-blocking, when the target is CUDA and ``td`` is on the CPU)."""
    if td.device == device:
        return td
    if device.type == "cuda" and (td.device is None or td.device.type == "cpu"):
        return td.pin_memory().to(device, non_blocking=True)
    return td.to(device)
