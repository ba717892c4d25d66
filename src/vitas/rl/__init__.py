"""PPO trainer: ``vitas train`` (vitas.rl.train) and ``vitas eval`` (vitas.rl.evaluate).

vitas.rl.config    TrainConfig + presets ('cpu', 'paper')
vitas.rl.ppo       actor-critic heads, GAE, reward normalisation, the PPO update
vitas.rl.train     the training loop, checkpoints, resume, logging
vitas.rl.evaluate  evaluation with a Wilson 95% interval, optional video
"""
