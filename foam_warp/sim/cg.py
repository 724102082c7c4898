"""The pressure solver's conjugate gradient loop over the fused kernels of ``kernels/pcg.py``.

The founding brief (docs/design.md#departures-from-the-founding-brief) asked for
``warp.optim.linear.cg`` with ``LinearOperator``s. That solver runs separate kernels for every
dot product, axpy and operator application (about 7 launches and 2 passes over each vector per
iteration beyond the preconditioner); here each dot product is fused
into the kernel that produces its operands, 4 launches plus a one-thread check per iteration,
with the same iteration, stopping rule and statistics (see ``kernels/pcg.py``).
"""
from __future__ import annotations

import warp as wp

from foam_warp.kernels import pcg


class FusedCG:
    """One preconditioned CG solve of A x = b on a dense ``shape`` grid with active-cell ``diag``
    and active rows ``rows`` (``pressure.active_rows``).

    ``r`` holds b on entry and the residual on exit; ``x`` must be 0 on entry (the pressure, reset
    by the assembly). ``precondition(r, z, state, dots)`` writes z = M r (z is 0 on entry
    to a solve) and records r.z in dots[state[0], RZ]. ``run()`` is a device-side loop
    (``wp.capture_while``, graph-capturable) when ``device_loop``, else a host loop that reads the
    condition after every iteration.
    Afterwards ``state[0]`` is the iteration count, ``dots[state[0], RR]`` holds the final r.r
    (``pcg.dot_total``) and ``tol_sq[0]`` the squared absolute tolerance.
    """

    def __init__(self, shape, rows, diag, r, x, precondition, tolerance: float, maxiter: int, device_loop: bool):
        self.shape = tuple(shape)
        self.rows, self.diag, self.r, self.x = rows, diag, r, x
        self.precondition = precondition
        self.tolerance = float(tolerance)
        self.maxiter = int(maxiter)
        self.device_loop = bool(device_loop)
        d = r.device
        n = int(r.shape[0])
        self.z = wp.zeros(n, dtype=float, device=d)
        self.p = wp.zeros(n, dtype=float, device=d)
        self.q = wp.zeros(n, dtype=float, device=d)
        self.dots = wp.zeros((self.maxiter + 1, 3, pcg.reduction_slots(d)), dtype=float, device=d)
        self.tol_sq = wp.zeros(1, dtype=float, device=d)
        self.state = wp.zeros(2, dtype=wp.int32, device=d)
        self.condition = self.state[1:2]

    def run(self) -> None:
        self.dots.zero_()
        self.z.zero_()  # 0 at the cells inactive in this solve, as the preconditioners may rely on
        pcg.init(self.r, self.p, self.q, self.dots)
        pcg.start(self.tolerance, self.maxiter, self.dots, self.tol_sq, self.state)
        self.precondition(self.r, self.z, self.state, self.dots)
        if self.device_loop:
            wp.capture_while(self.condition, self.iteration)
        else:
            while int(self.state.numpy()[1]) != 0:
                self.iteration()

    def iteration(self) -> None:
        pcg.direction(self.shape, self.rows, self.diag, self.z, self.state, self.dots, self.p)
        pcg.operator_dot(self.shape, self.rows, self.diag, self.p, self.state, self.q, self.dots)
        pcg.update_dot(self.shape, self.rows, self.diag, self.p, self.q, self.state, self.x, self.r, self.dots)
        pcg.check(self.maxiter, self.dots, self.tol_sq, self.state)
        self.precondition(self.r, self.z, self.state, self.dots)
