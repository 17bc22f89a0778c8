"""The experiment pipeline (docs/model.md §5–8): experiment configs, the runs directory, HDF5
logs, optimisers, the evolution driver, the summary, re-tests and statistics. Builds on `sim`;
imports nothing from `analysis` or `bench`."""
