"""Closed-loop evaluation of the guard (issue #7): highway-env episodes, policy -> guard -> simulator.

- :mod:`services.eval.adapters`: highway-env kinematics -> guard steps (ego frame: x forward, y left; lanes
  4 m, so ``lane_half_width_m=2.0``) and guard actions -> meta-actions.
- :mod:`services.eval.policies`: noisy rule expert, always-accelerate, random, LLM driver (OpenAI-compatible).
- :mod:`services.eval.guard`: the modes (off, static n=1, conservative, constrained, guardad n=4, nN sweeps)
  and the guard, in process (``build_gateway``) or a server (``AsyncGuardClient``).
- :mod:`services.eval.runner`: episodes and suites; :mod:`services.eval.metrics`: Wilson intervals, McNemar,
  failure classes; :mod:`services.eval.report`: Markdown and PNG; :mod:`services.eval.cli`: ``guardad eval``.

Not done yet (issue #7 stays open for them): learning the nMLN weights from logged rollouts (the episode logs,
``Job(keep_log=True)``, carry per-step proposed/final actions, active and violated constraints — the input the
hindsight labels need), the SUMO tier (pedestrians, lights, turns), arrival-rate targets on SUMO, and the k
sweep.
"""
