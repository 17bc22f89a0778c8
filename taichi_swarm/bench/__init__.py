"""`make bench` (README, "Speed"): evaluation rates against the NumPy reference (`speed`), cost
growth over S and N (`growth`), CPU-against-GPU agreement (`agreement`) and peak memory
(`memory`). Builds on `sim` and `study`."""
