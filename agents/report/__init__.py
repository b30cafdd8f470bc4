"""Study reports: the statistics core, tables, Markdown, figures and README blocks (``uno-gym study report``,
the headline block)."""
