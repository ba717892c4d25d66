"""Experiments at scale: grids of runs and the reports that compare them.

* ``vitas.experiments.sweep``: ``vitas sweep``, one PPO run per (task, method, seed, grid point)
  on Ray Tune, each a normal ``vitas train`` run folder; resumable and idempotent.
  ``vitas.experiments.trial``: one such run, as a Ray worker runs it (folder state, lock, trainer
  subprocess, failure record).
* ``vitas.experiments.report``: ``vitas report``, paper-style tables (Markdown, LaTeX), aggregate
  statistics and learning curves read from run folders only; ``vitas.experiments.tables``: its
  cells and the ablation table (Table V).
* ``vitas.experiments.stats``: IQM, stratified bootstrap confidence intervals and the probability
  of improvement (the computations of the ``rliable`` package, in numpy).
* ``vitas.experiments.paper_results``: the paper's Tables I, III, V and VI as data.

The layer sits above ``vitas.rl`` (it runs ``vitas train``) and below ``vitas.cli``; ``stats``
and ``paper_results`` import nothing of vitas. docs/experiments.md is the guide.
"""
