"""``Workspace``: the scratch the stages share, allocated once and handed to each stage that uses it
(docs/design.md#stages).

Scratch holds nothing from one stage call to the next, so stages that never run at the same time
share it instead of allocating their own: the solver's P2G, extrapolation and G2P, and the foam's
rebuild of the grid fields from the water (foam_warp/foam/water.py), which runs between steps. The
one array of ``TransferState`` that lives longer, ``particle_dv_sum`` (a step's velocity change,
summed over its substeps and read after the step as the water's accelerations), is the solver's
alone: the rebuild does not touch it. Nothing here is state (foam_warp/sim_state.py): a checkpoint
holds none of it.
"""
from __future__ import annotations

from dataclasses import dataclass

from .sim.state import TransferState


@dataclass
class Workspace:
    """``transfer``: the particle-grid transfers' scratch (``TransferState``) for ``capacity``
    water particles on ``grid``."""

    transfer: TransferState

    @classmethod
    def allocate(cls, grid, capacity: int, device) -> "Workspace":
        return cls(transfer=TransferState.allocate(grid, capacity, device))
