"""``vitas envs``: list the registered tasks, or save a picture of one.

  vitas envs list
  vitas envs show TASK --out FILE.png [--steps N] [--seed S] [--option key=value ...]

Option values are Python literals where they parse (``image_size=96``, ``render_camera=False``,
``peg_shapes=('box','rect')``), else strings (``tactile_model=real16``, ``peg_shapes=box,rect``).
"""

from __future__ import annotations

import argparse
import ast
import sys
from typing import Any


def _parse_option(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ValueError(f"--option must be key=value, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ValueError(f"--option has an empty key: {text!r}")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return key, value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vitas envs", description="list tasks / render a picture of a task"
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="print every registered task with its family and description")
    s = sub.add_parser("show", help="run a few steps and save camera + tactile maps to a PNG")
    s.add_argument("task")
    s.add_argument("--out", required=True, help="output PNG path")
    s.add_argument("--steps", type=int, default=20, help="environment steps to run (default 20)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="task option (repeatable)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    from vitas.envs import list_tasks, task_info

    if args.cmd == "list":
        tasks = list_tasks()
        width = max((len(t) for t in tasks), default=4)
        for t in tasks:
            info = task_info(t)
            print(f"{t:<{width}}  [{info.family}]  {info.description}")
        return 0
    try:
        options = dict(_parse_option(o) for o in args.option)
        from vitas.envs.show import render_task_png

        path = render_task_png(args.task, args.out, steps=args.steps, seed=args.seed, **options)
    except ValueError as e:
        print(f"vitas envs show: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
