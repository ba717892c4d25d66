"""The ``vitas`` command: a thin dispatcher to each subcommand's own ``main(argv)``."""

from __future__ import annotations

import importlib
import sys

import vitas
from vitas.device import pick_device, pick_precision
from vitas.provenance import git_commit, library_versions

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
    "sweep": ("vitas.experiments.sweep:main", "run a task x method x seed grid on Ray (resumable)"),
    "report": ("vitas.experiments.report:main", "tables, statistics and curves of run folders"),
    "import-demos": ("vitas.robot.importer:main", "teleoperation recording -> demos.zarr (docs/robot.md)"),
    "lerobot": ("vitas.robot.lerobot:main", "export / import a LeRobot v3 dataset (docs/robot.md)"),
    "export": ("vitas.export:main", "export a run's policy as a self-contained bundle folder"),
    "serve": ("vitas.serve:main", "serve a policy bundle to a robot (WebSocket + msgpack)"),
    "figures": ("vitas.figures:main", "the paper's reconstruction figures from checkpoints"),
}


def version_text() -> str:
    """``vitas --version``: vitas, its git commit when run from a checkout, the library versions
    and the device and encoder precision that ``--device auto --precision auto`` would pick."""
    commit = git_commit()
    lines = [f"vitas {vitas.__version__}" + (f" (git {commit})" if commit else "")]
    lines += [f"{k} {v or 'not installed'}" for k, v in library_versions().items()]
    dev = pick_device("auto")
    dtype = pick_precision("auto", dev)
    lines.append(f"device {dev}, encoder precision {'bf16' if dtype is not None else 'fp32'} (auto)")
    return "\n".join(lines)


def _usage() -> str:
    lines = ["usage: vitas COMMAND [ARGS...]", "       vitas --version", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "`vitas COMMAND --help` for each command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(version_text())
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
