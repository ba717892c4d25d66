"""Pick the torch device: CUDA when present, else Apple MPS, else CPU; or the one asked for."""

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
