"""The policy: features, configs, behaviour cloning, PPO, DAgger, perception-noise augmentation, loading."""
