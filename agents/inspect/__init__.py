"""Looking at episodes (``uno-gym inspect diagnose | delta-profile``): per-step fused maps, deviation ratios, links."""
