"""Pick the torch device (CUDA when present, else Apple MPS, else CPU) and the encoders' compute
precision (bfloat16 autocast where the hardware has native bfloat16, else float32)."""

from __future__ import annotations

import torch

VALID_DEVICES = ("auto", "cpu", "cuda", "cuda:N", "mps")


def pick_device(requested: str = "auto") -> torch.device:
    """Return the device to train on.

    ``"auto"``: CUDA if available, else MPS if available, else CPU. Any other value
    (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"``) is checked for availability and raises a
    ValueError naming the value when that device cannot be used on this machine.
    """
    req = str(requested).strip().lower()
    if req == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    try:
        dev = torch.device(req)
    except (RuntimeError, ValueError) as e:
        raise ValueError(
            f"device={requested!r} is not a device name; valid: {', '.join(VALID_DEVICES)}"
        ) from e
    if dev.type == "cpu":
        return dev
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device={requested!r} requested but CUDA is not available on this machine "
                f"(torch {torch.__version__}); use device='auto' or 'cpu'"
            )
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise ValueError(f"device={requested!r}: only {n} CUDA device(s) (0..{n - 1})")
        return dev
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise ValueError(f"device={requested!r} requested but MPS is not available")
        return dev
    raise ValueError(f"device={requested!r} is not supported; valid: {', '.join(VALID_DEVICES)}")


VALID_PRECISIONS = ("auto", "fp32", "bf16")


def fused_optimizer(device: torch.device) -> bool | None:
    """``fused=`` for torch's Adam/AdamW on ``device``: True on CPU and CUDA (one kernel over all
    parameters; on a CPU ~3x faster than the per-tensor loop, the same update rule), else None
    (torch's default implementation, e.g. on MPS)."""
    return True if device.type in ("cpu", "cuda") else None


def cpu_has_native_bf16() -> bool:
    """True when this CPU computes bfloat16 natively (Intel AMX tiles or AVX512-BF16).

    Without them oneDNN emulates bfloat16 and autocast is slower than float32.
    """
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        fn = getattr(torch.cpu, name, None)
        try:
            ok = fn is not None and bool(fn())
        except Exception:  # noqa: BLE001  (a private probe; absent or failing means "no")
            ok = False
        if ok:
            return True
    return False


def pick_precision(requested: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for the encoders on ``device``, or None for plain float32.

    ``"fp32"``: None. ``"bf16"``: torch.bfloat16 (a ValueError on a CUDA GPU without bfloat16 or
    on MPS). ``"auto"``: bfloat16 on a CUDA GPU that supports it and on a CPU with native bfloat16
    (:func:`cpu_has_native_bf16`), float32 elsewhere. Only the convolutional / linear encoder
    layers run in bfloat16 (weights, optimizer state, losses and the policy heads stay float32);
    on the 2-core AMX CPUs of this project it makes the ViTaS PPO update ~1.5x faster
    (docs/benchmarks.md).
    """
    req = str(requested).strip().lower()
    if req not in VALID_PRECISIONS:
        raise ValueError(f"precision={requested!r} is invalid; allowed: {' | '.join(VALID_PRECISIONS)}")
    if req == "fp32":
        return None
    if device.type == "cuda":
        ok = torch.cuda.is_bf16_supported()
    elif device.type == "cpu":
        ok = cpu_has_native_bf16() if req == "auto" else True
    else:
        ok = False
    if req == "bf16" and not ok:
        raise ValueError(f"precision='bf16' is not supported on device {device}; use 'fp32' or 'auto'")
    return torch.bfloat16 if ok else None
