"""The ``vitas`` command: a thin dispatcher to each subcommand's own ``main(argv)``."""

from __future__ import annotations

import importlib
import sys

# subcommand -> ("module:function", one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("vitas.demo:main", "short representation-learning run on synthetic paired data"),
    "train": ("vitas.rl.train:main", "train a policy with PPO (ViTaS by default)"),
    "eval": ("vitas.rl.evaluate:main", "evaluate a run folder or checkpoint"),
    "envs": ("vitas.envs.cli:main", "list tasks / render a picture of a task"),
    "methods": ("vitas.methods.cli:main", "list representation methods"),
    "collect": ("vitas.il.collect:main", "collect scripted expert demonstrations"),
    "train-il": ("vitas.il.train:main", "train a Diffusion Policy"),
    "eval-il": ("vitas.il.evaluate:main", "evaluate a Diffusion Policy run"),
}


def _usage() -> str:
    lines = ["usage: vitas COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "`vitas COMMAND --help` for each command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"vitas: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    mod, fn = COMMANDS[cmd][0].split(":")
    result = getattr(importlib.import_module(mod), fn)(rest)
    return int(result or 0)


if __name__ == "__main__":
    raise SystemExit(main())
