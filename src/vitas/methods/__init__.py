"""Method registry: ViTaS, its ablations and the paper's baselines under one contract.

``build_method(name, spec, **options)`` returns a ``vitas.methods.base.Method``. Factories are
"module:function" strings; each takes ``(spec: ObsSpec, **options)`` and validates its options.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from vitas.methods.base import BatchInfo, Method, MethodOutput
from vitas.spec import ObsSpec


@dataclass(frozen=True)
class MethodInfo:
    name: str
    factory: str  # "module:function"
    description: str
    reference: str  # paper reference (table / citation)

    def load_factory(self) -> Callable[..., Method]:
        mod, fn = self.factory.split(":")
        return getattr(importlib.import_module(mod), fn)


_METHODS: dict[str, MethodInfo] = {}


def register_method(name: str, factory: str, description: str, reference: str) -> None:
    _METHODS[name] = MethodInfo(name, factory, description, reference)


def list_methods() -> list[str]:
    return sorted(_METHODS)


def method_info(name: str) -> MethodInfo:
    if name not in _METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(list_methods())}")
    return _METHODS[name]


def build_method(name: str, spec: ObsSpec, **options: Any) -> Method:
    """Build method ``name`` for observations of ``spec``; bad options raise ValueError."""
    return method_info(name).load_factory()(spec, **options)


for _mod in ("vitas.methods.vitas_methods", "vitas.methods.baselines"):
    try:
        importlib.import_module(_mod)
    except ModuleNotFoundError as _e:  # a method family not written yet
        if _e.name != _mod:
            raise

__all__ = [
    "BatchInfo", "Method", "MethodInfo", "MethodOutput", "build_method", "list_methods",
    "method_info", "register_method",
]
