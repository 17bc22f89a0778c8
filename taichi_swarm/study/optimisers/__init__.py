"""Optimisers of an evolution run, one module each (docs/model.md §7): `de` (Differential
Evolution, the study's). Each offers init/ask/tell over a batch of runs, seeded from the
experiment seed, with a state rebuilt from the run log on resume."""
