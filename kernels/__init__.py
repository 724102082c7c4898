"""Warp kernels of foam_warp, one module per stage (docs/design.md#principles).

Installed as ``foam_warp.kernels``. Modules here know arrays and structs only and import
nothing from the rest of foam_warp.
"""
