"""Policies (``uno_gym.agents.policy``) and the robustness study on the perception wrapper, one folder per job:
``engine`` (run a study), ``report``, ``benchmark``, ``calibrate``, ``inspect``."""
