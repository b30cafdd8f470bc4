"""The benchmark protocol: its data and prose, endpoints, non-inferiority, the leaderboard and ``uno-gym benchmark``."""
