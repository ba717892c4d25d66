"""ViTaS and its ablations (paper Table IV / Table V) as registered methods.

Every name builds a ``ViTaSRepresentation``; the ablations only change defaults, so
``--method vitas-no-cvae`` and ``--method vitas --method-option use_cvae=False`` are the same.
"""

from __future__ import annotations

from typing import Any

from vitas.methods import register_method
from vitas.representation import ViTaSConfig, ViTaSRepresentation
from vitas.spec import ObsSpec

# name -> (defaults over ViTaSConfig, description, paper reference)
PRESETS: dict[str, tuple[dict[str, Any], str, str]] = {
    "vitas": ({}, "ViTaS: soft fusion contrastive + CVAE, one encoder per phase", "ViTaS, Sec. III"),
    "vitas-released": (
        {"variant": "released", "k": 5, "lam": 0.1, "mu": 0.01},
        "ViTaS as in the authors' released code (both directions every update, K=5, lambda=0.1, mu=0.01)",
        "released code (notes)",
    ),
    "vitas-intra": ({"variant": "intra"}, "ViTaS with Eq. (1) read literally (intra-modal logits, CoCLR-style)", "Eq. (1)"),
    "vitas-no-tactile": ({"use_tactile": False}, "ablation TA: no tactile input, image encoder only", "Table IV, TA"),
    "vitas-unified": ({"unified": True}, "ablation U: one shared encoder for image and touch", "Table IV, U"),
    "vitas-no-contrastive": ({"lam": 0.0}, "ablation S: without the soft fusion contrastive loss", "Table IV, S"),
    "vitas-no-cvae": ({"use_cvae": False}, "ablation C: without the CVAE", "Table IV, C"),
    "vitas-time-contrastive": (
        {"variant": "time"}, "ablation TC: temporal neighbours as positives instead of top-K", "Table IV, TC"
    ),
    "cnn": (
        {"lam": 0.0, "use_cvae": False},
        "plain CNN encoders (vision + touch concatenated), no auxiliary loss",
        "reference point",
    ),
}


def _factory(preset: str):
    defaults = PRESETS[preset][0]

    def build(spec: ObsSpec, **options: Any) -> ViTaSRepresentation:
        valid = set(ViTaSConfig.__dataclass_fields__)
        unknown = sorted(set(options) - valid)
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for method {preset!r}; valid: {sorted(valid)}")
        rep = ViTaSRepresentation(spec, ViTaSConfig(**{**defaults, **options}))
        rep.name = preset
        return rep

    build.__name__ = f"build_{preset.replace('-', '_')}"
    return build


for _name, (_d, _desc, _ref) in PRESETS.items():
    globals()[f"build_{_name.replace('-', '_')}"] = _factory(_name)
    register_method(_name, f"vitas.methods.vitas_methods:build_{_name.replace('-', '_')}", _desc, _ref)
