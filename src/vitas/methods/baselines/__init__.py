"""The paper's six comparison methods (Table I) under the one method contract.

Each is "encoders + policy feature + its own named auxiliary losses", trained jointly with PPO
(the auxiliary losses are added to the PPO loss on every minibatch, as the ViTaS paper ran them).
Facts behind each implementation: shared/notes/baselines.md; adaptations: docs/methods.md and
each module's docstring.
"""

from __future__ import annotations

from vitas.methods import register_method

_B = "vitas.methods.baselines"

register_method(
    "m3l",
    f"{_B}.m3l:build_m3l",
    "M3L: visuo-tactile masked autoencoder (ViT, mask 0.95, image + 10 x tactile patch MSE)",
    "Table I, M3L (Sferrazza et al. 2023)",
)
register_method(
    "vtt",
    f"{_B}.vtt:build_vtt",
    "VTT: visuo-tactile transformer with alignment + contact BCE and reconstruction",
    "Table I, VTT (Chen et al., CoRL 2022)",
)
register_method(
    "poe",
    f"{_B}.poe:build_poe",
    "PoE: product-of-experts Gaussian fusion with prior, KL 0.05, pairing + contact BCE",
    "Table I, PoE (Lee et al. 2019/2020)",
)
register_method(
    "concat",
    f"{_B}.poe:build_concat",
    "Concat: deterministic MLP fusion of vision + touch, pairing + contact BCE",
    "Table I, Concat (Lee et al. 2019/2020)",
)
register_method(
    "mvitac",
    f"{_B}.mvitac:build_mvitac",
    "MViTac: intra + inter-modal NT-Xent with momentum (EMA 0.99) key encoders",
    "Table I, MVT (Dave et al. 2024)",
)
register_method(
    "convitac",
    f"{_B}.convitac:build_convitac",
    "ConViTac: contrastive condition embedding as attention query over fused features",
    "Table I, CVT (Wu et al. 2025)",
)

BASELINES = ("m3l", "vtt", "poe", "concat", "mvitac", "convitac")
