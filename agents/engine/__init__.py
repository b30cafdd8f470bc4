"""The study engine: the plan, workers, backends (local / Ray), the crash-safe store, the run (``uno-gym evaluate``),
merges of studies and videos."""
