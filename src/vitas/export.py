"""``vitas export RUN --out BUNDLE``: a self-contained policy bundle of a trained run.

  vitas export runs/insertion-easy__dp-vitas__s1__20261213-012345 --out bundles/insertion
  vitas export RUN --checkpoint RUN/checkpoints/step_0000002000 --out bundles/b2000 --no-ema
  vitas export runs/insertion-easy__vitas__s1__... --out bundles/ppo      # a PPO run too

Writes the folder BUNDLE (which must not exist): weights.safetensors + bundle.json (config,
method name and options, observation spec, normaliser statistics, action horizon, dtype); see
``vitas.policy`` and docs/robot.md "Policy bundle". Load it with ``vitas.policy.load(BUNDLE)``
or serve it with ``vitas serve BUNDLE``. Prints one JSON line describing the bundle.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from typing import Annotated

import tyro

from vitas.config import parse_cli, run_command
from vitas.policy import export_bundle, load

PROG = "vitas export"


@dataclass
class ExportConfig:
    """Export a run's policy as a self-contained bundle folder."""

    run: Annotated[str, tyro.conf.Positional]
    """run folder (its newest checkpoint; IL or PPO) or a checkpoint path"""
    out: str
    """bundle folder to create (must not exist)"""
    checkpoint: str | None = None
    """a specific checkpoint (RUN/checkpoints/step_<N>) instead of the newest"""
    ema: bool = True
    """Diffusion Policy: bundle the EMA weights (--no-ema: the raw weights)"""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        cfg = parse_cli(ExportConfig, argv, prog=PROG, description=__doc__.split("\n")[0])
        out = export_bundle(cfg.run, cfg.out, checkpoint=cfg.checkpoint, use_ema=cfg.ema)
        spec = load(out).spec  # validates what was written
        print(json.dumps({"bundle": str(out), "spec": spec.to_dict()}))
        return 0

    return run_command(PROG, body)


if __name__ == "__main__":
    raise SystemExit(main())
