"""The U-Net denoising step on ONNX Runtime: the sampler's fast path on a CPU.

At batch 1 (the policy server, the closed-loop evaluator) one U-Net call is ~200 small operators
on tensors of a few KB, and most of its time is per-operator overhead, not arithmetic. The
TorchScript trace (``ConditionalUnet1D.traced_step``) removes Python's share of it; ONNX Runtime
removes most of the rest (fused operators, no dispatcher): one batch-1 call of the default
U-Net (64, 128, 256) takes ~2.8 ms against ~5 ms traced on the same core (docs/benchmarks.md,
"Policy server latency"), so a DDIM-16 chunk spends ~45 ms in the U-Net instead of ~80.

``onnx_step(unet, x, packed)`` exports ``unet(x, films=unet.unpack_films(packed))``
(``_PackedFilmStep``: one row [B, F] of ``precompute_packed_films``, every block's FiLM (scale,
bias) of one denoising step, as the one input besides x, so one graph serves every step) with
``torch.onnx.export``, opens it in an ``onnxruntime.InferenceSession`` on the CPU, and returns
``step(x, packed_row) -> eps`` (torch tensors in and out).
The graph holds a copy of the weights, so the cache key holds every parameter's version counter:
an optimizer step or ``load_state_dict`` exports again (~0.5 s) instead of running stale weights.
Equal to the eager step up to float32 summation order (tests/il/test_onnx_step.py: < 1e-5).

Needs ``onnxruntime`` and ``onnx`` (the exporter's serialiser), both vitas dependencies;
``available()`` says whether they import.
"""

from __future__ import annotations

import io
import warnings
import weakref
from collections.abc import Callable

import torch
from torch import Tensor

from vitas.il.unet import ConditionalUnet1D, _PackedFilmStep

# sessions per U-Net, outside the module (not in its state_dict, not deep-copied with it)
_SESSIONS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_MAX_CACHED = 4


def available() -> bool:
    """Whether ONNX Runtime and the ONNX exporter's dependencies import here."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def _export(unet: ConditionalUnet1D, x: Tensor, packed: Tensor) -> bytes:
    """The ONNX model (bytes) of ``_PackedFilmStep(unet)`` for inputs shaped like (x, packed)."""
    buf = io.BytesIO()
    training = unet.training
    unet.eval()
    try:
        with warnings.catch_warnings(), torch.no_grad():
            # the TorchScript-based exporter: 0.5 s here against ~7 s for the dynamo one, and no
            # onnxscript needed; its DeprecationWarning and the shape checks' TracerWarnings
            # are expected (the shapes are fixed per cached session)
            warnings.simplefilter("ignore")
            torch.onnx.export(_PackedFilmStep(unet), (x, packed), buf, input_names=["x", "film"],
                              output_names=["eps"], opset_version=17, dynamo=False)
    finally:
        unet.train(training)
    return buf.getvalue()


class OnnxStep:
    """One ONNX Runtime session of the U-Net step for one input shape: ``step(x, packed_row)``."""

    def __init__(self, model: bytes, threads: int) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, threads)
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3  # errors only
        self.session = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])

    def __call__(self, x: Tensor, packed: Tensor) -> Tensor:
        feed = {"x": x.detach().contiguous().numpy(), "film": packed.detach().contiguous().numpy()}
        return torch.from_numpy(self.session.run(None, feed)[0])


def onnx_step(unet: ConditionalUnet1D, x: Tensor, packed: Tensor) -> Callable | None:
    """An ONNX Runtime session of one U-Net step for x's shape (``packed``: one row [B, F] of
    ``unet.precompute_packed_films``), or None (not possible here).

    None when x is not a float32 CPU tensor, or when ONNX Runtime is missing or the export
    fails (then with a RuntimeWarning naming why); the caller then uses the trace or eager.
    Cached per (shape, torch thread count, parameter storage and versions).
    """
    if x.device.type != "cpu" or x.dtype != torch.float32 or not available():
        return None
    params = list(unet.parameters())
    key = (tuple(x.shape), tuple(packed.shape), torch.get_num_threads(),
           tuple(p.data_ptr() for p in params), tuple(p._version for p in params))
    cache = _SESSIONS.setdefault(unet, {})
    if key not in cache:
        if len(cache) >= _MAX_CACHED:
            cache.clear()
        try:
            cache[key] = OnnxStep(_export(unet, x.detach(), packed.detach()), torch.get_num_threads())
        except Exception as err:  # noqa: BLE001 - any exporter / runtime failure: trace instead
            warnings.warn(f"ONNX export of the U-Net step failed ({type(err).__name__}: {err}); "
                          "sampling with the TorchScript trace", RuntimeWarning, stacklevel=2)
            cache[key] = None
    return cache[key]
