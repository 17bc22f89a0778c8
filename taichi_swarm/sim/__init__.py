"""The model (docs/model.md §1–6): seeds and spawns, landscapes, the Taichi kernels, the
batched simulator, `evaluate`, and the NumPy reference that tests it. Imports nothing from
`study`, `analysis` or `bench`."""
