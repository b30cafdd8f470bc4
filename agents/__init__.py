"""Policies and the robustness study (SB3) on top of the perception wrapper."""
