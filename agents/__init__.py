"""Policies (``uno_gym.agents.policy``) and the robustness study (``uno_gym.agents.study``) on the perception wrapper."""
