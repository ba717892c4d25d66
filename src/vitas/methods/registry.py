"""The method registry: every ``MethodEntry`` of ViTaS and the baselines, by name.

``build_method(name, spec, **options)`` returns a ``vitas.methods.base.Method``. Entries are
declared next to their implementations, in a module-level ``METHODS`` tuple: the ViTaS family in
``vitas.methods.vitas`` and every module of the ``vitas.methods.baselines`` package (found by
walking the package, so adding a method is one file). Code outside vitas registers its own
methods with ``register_method(MethodEntry(...))``.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
from typing import Any

import vitas.methods.baselines as _baselines
import vitas.methods.vitas as _vitas_family
from vitas.methods.base import FAMILIES, Method, MethodEntry
from vitas.spec import ObsSpec

_METHODS: dict[str, MethodEntry] = {}


def register_method(entry: MethodEntry, replace: bool = False) -> MethodEntry:
    """Add ``entry`` to the registry (ValueError if the name is taken, unless ``replace``;
    TypeError if ``entry`` is not a MethodEntry)."""
    if not isinstance(entry, MethodEntry):
        raise TypeError(f"register_method needs a MethodEntry, got {type(entry).__name__}")
    if entry.name in _METHODS and not replace and _METHODS[entry.name] is not entry:
        raise ValueError(f"method {entry.name!r} is already registered")
    _METHODS[entry.name] = entry
    return entry


def unregister_method(name: str) -> None:
    """Remove method ``name`` (for tests and plugins that register temporary methods)."""
    _METHODS.pop(name, None)


def list_methods(family: str | None = None) -> list[str]:
    """Registered method names, sorted; only those of ``family`` when given."""
    if family is not None and family not in FAMILIES:
        raise ValueError(f"family={family!r} is invalid; allowed: {' | '.join(FAMILIES)}")
    return sorted(n for n, e in _METHODS.items() if family is None or e.family == family)


def method_info(name: str) -> MethodEntry:
    """The entry of method ``name`` (ValueError listing the valid names if unknown)."""
    if name not in _METHODS:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(list_methods())}")
    return _METHODS[name]


def pinned_method_options(name: str, spec: ObsSpec, options: dict[str, Any],
                          recorded: Any) -> dict[str, Any]:
    """The options that rebuild method ``name`` as a run recorded it: every field of
    ``recorded`` (the method's ``config_dict()`` when the run was trained, JSON form) whose value
    differs when the method is built from ``options`` today, with the recorded value; {} when
    none differs or there is no record. So a checkpoint keeps its method when a default changes
    (a constructor default or a preset's option): resume, ``vitas eval`` and ``vitas export``
    add these to the options they build with. A recorded field the method no longer has is
    kept (building then fails with its name)."""
    if not isinstance(recorded, dict):
        return {}
    return method_config_pins(build_method(name, spec, **options), recorded)


def method_config_pins(method: Method, recorded: Any) -> dict[str, Any]:
    """The fields of ``recorded`` (a ``config_dict()``, JSON form) that ``method`` as built has
    with another value (or not at all), with the recorded values ({} without a record)."""
    if not isinstance(recorded, dict):
        return {}
    now = json.loads(json.dumps(method.config_dict()))
    missing = object()
    return {k: v for k, v in recorded.items() if now.get(k, missing) != v}


def preset_options(preset: str, name: str) -> dict[str, object]:
    """The options training preset ``preset`` gives method ``name`` ({} when it gives none)."""
    return method_info(name).preset_options(preset)


def preset_train_options(preset: str, name: str) -> dict[str, object]:
    """The training settings preset ``preset`` gives runs of method ``name`` ({} when none, and
    for a name that is not registered: building the method reports that)."""
    try:
        info = method_info(name)
    except ValueError:
        return {}
    return info.preset_train_options(preset)


def build_method(name: str, spec: ObsSpec, **options: object) -> Method:
    """Build method ``name`` for observations of ``spec``; bad options raise ValueError."""
    method = method_info(name).build(spec, **options)
    method.name = name
    return method


def _collect() -> None:
    modules = [_vitas_family] + [
        importlib.import_module(f"{_baselines.__name__}.{m.name}")
        for m in sorted(pkgutil.iter_modules(_baselines.__path__), key=lambda m: m.name)
        if not m.name.startswith("_")
    ]
    for mod in modules:
        for entry in getattr(mod, "METHODS", ()):
            register_method(entry)


_collect()

__all__ = [
    "build_method", "list_methods", "method_config_pins", "method_info", "pinned_method_options",
    "preset_options", "register_method", "unregister_method",
]
