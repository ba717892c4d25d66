"""Imitation learning: Diffusion Policy with ViTaS / CNN / transformer observation encoders.

  vitas.il.unet      ConditionalUnet1D (FiLM-conditioned 1-D U-Net over action sequences)
  vitas.il.policy    DiffusionPolicy, its config, normaliser, encoders, EMA and checkpoint helpers
  vitas.il.data      demos.zarr storage (DemoWriter / open_demos) and DemoSequenceDataset
  vitas.il.experts   scripted experts for stack, wipe, assembly
  vitas.il.collect   `vitas collect`     vitas.il.train  `vitas train-il`
  vitas.il.evaluate  `vitas eval-il`
Submodules are imported on use (simulators and diffusers load lazily).
"""
