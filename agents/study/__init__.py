"""The robustness study: plan, workers, backends (local / Ray), the crash-safe store, statistics, reports, video."""
