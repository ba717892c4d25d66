"""``vitas methods``: list the registered representation methods, or show one method's options.

vitas methods list            every method with a one-line description and its paper reference
vitas methods show NAME       the method's description, reference, factory and default options
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import json
import textwrap

from vitas.methods import build_method, list_methods, method_info
from vitas.spec import ObsSpec

# spec used only to instantiate a method for ``show`` (the gripper tasks' observation)
_SHOW_SPEC = ObsSpec(rgb=(4, 64, 64, 3), tactile=(4, 6, 32, 32), proprio=(4, 10))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vitas methods", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd")
    sub.add_parser("list", help="list every registered method")
    show = sub.add_parser("show", help="show one method's options")
    show.add_argument("name", help="method name (see `vitas methods list`)")
    return p


def _field_docs(config_cls: type) -> dict[str, str]:
    """Field docstrings (the string literal right after each field) of a dataclass config."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(config_cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for stmt, nxt in itertools.pairwise(body):
        if (
            isinstance(stmt, ast.AnnAssign)
            and isinstance(stmt.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[stmt.target.id] = " ".join(nxt.value.value.split())
    return docs


def _list() -> int:
    names = list_methods()
    width = max(len(n) for n in names)
    for n in names:
        info = method_info(n)
        print(f"{n:<{width}}  {info.description}  [{info.reference}]")
    return 0


def _show(name: str) -> int:
    info = method_info(name)
    print(f"{info.name}: {info.description}")
    print(f"reference: {info.reference}")
    print(f"factory:   {info.factory}")
    method = build_method(name, _SHOW_SPEC)
    cfg = getattr(method, "config", None)
    print("options (defaults; pass as --method-option KEY=VALUE):")
    docs = _field_docs(type(cfg)) if dataclasses.is_dataclass(cfg) else {}
    for k, v in method.config_dict().items():
        doc = docs.get(k, "")
        for klass in type(cfg).__mro__[1:] if cfg is not None else ():
            if not doc and dataclasses.is_dataclass(klass):
                doc = _field_docs(klass).get(k, "")
        print(f"  {k} = {json.dumps(v)}" + (f"    # {doc}" if doc else ""))
    n_params = sum(p.numel() for p in method.parameters())
    n_train = sum(p.numel() for p in method.parameters() if p.requires_grad)
    print(
        f"for the gripper spec {_SHOW_SPEC}: feature_dim={method.feature_dim}, "
        f"parameters={n_params} ({n_train} trainable)"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.cmd in (None, "list"):
        return _list()
    try:
        return _show(args.name)
    except ValueError as e:  # unknown method name
        print(f"vitas methods: {e}")
        return 2
