"""Config-driven ablations and sweeps (``qsne ablate SPEC.toml``): a study spec (``spec``), one
cell per (variant, training world) trained over all seeds in one vmapped program and evaluated on
the paper's paired trials (``cells``), local-process or Ray execution with resume (``runner``),
and the statistics (``stats``), tables and figures (``report``)."""
