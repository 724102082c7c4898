"""Pressure projection kernels: divergence, the matrix-free Poisson operator, gradient.

The discrete Poisson problem (Bridson, *Fluid Simulation for Computer Graphics*, ch. 5) lives
on the FLUID cells of the MAC grid (see ``common.py``). With dt / rho and dx folded into the
pressure (units of velocity * dx), for a FLUID cell c

    (A p)_c = sum over the 6 neighbours n that lie in the domain and are not SOLID of (p_c - p_n)

with p_n = 0 in AIR cells (free surface) and nothing from SOLID cells or domain walls
(Neumann: their face keeps the solid's velocity, which enters through the divergence).
The right-hand side is b_c = -(sum of outgoing face velocities of c), and the update
u_f -= p_right - p_left on every face between two non-solid cells with at least one FLUID
side makes the FLUID cells divergence free.

Vectors are flat (index ``(i * ny + j) * nz + k``), as the CG of ``pcg.py`` and the multigrid use them.
Each cell carries one byte ``diag``: the number of in-domain non-solid neighbours of an
*active* cell, 0 for inactive cells (AIR, SOLID, and FLUID cells walled in on all six sides,
whose row and column of A are empty). A acts on the active cells only, as an SPD matrix
(on every connected FLUID region that touches AIR), and returns 0 elsewhere.
"""
import warp as wp

from .common import FLUID, SOLID

wp.set_module_options({"enable_backward": False})


@wp.func
def flat_index(i: int, j: int, k: int, ny: int, nz: int):
    return (i * ny + j) * nz + k


@wp.func
def open_neighbour(level_type: wp.array[wp.uint8], i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """1 if cell (i, j, k) is inside the domain and not SOLID, else 0."""
    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
        return 0
    if int(level_type[flat_index(i, j, k, ny, nz)]) == SOLID:
        return 0
    return 1


@wp.func
def active_value(x: wp.array[float], diag: wp.array[wp.uint8], i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """x at cell (i, j, k) if it is an active cell of the domain, else 0."""
    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
        return 0.0
    n = flat_index(i, j, k, ny, nz)
    if diag[n] == wp.uint8(0):
        return 0.0
    return x[n]


@wp.func
def neighbour_sum(x: wp.array[float], diag: wp.array[wp.uint8], i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """Sum of x over the active 6-neighbours of (i, j, k)."""
    return (
        active_value(x, diag, i - 1, j, k, nx, ny, nz)
        + active_value(x, diag, i + 1, j, k, nx, ny, nz)
        + active_value(x, diag, i, j - 1, k, nx, ny, nz)
        + active_value(x, diag, i, j + 1, k, nx, ny, nz)
        + active_value(x, diag, i, j, k - 1, nx, ny, nz)
        + active_value(x, diag, i, j, k + 1, nx, ny, nz)
    )


@wp.func
def laplacian_at(x: wp.array[float], diag: wp.array[wp.uint8], i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """(A x) at cell (i, j, k); 0 at inactive cells."""
    c = flat_index(i, j, k, ny, nz)
    d = int(diag[c])
    if d == 0:
        return 0.0
    return float(d) * x[c] - neighbour_sum(x, diag, i, j, k, nx, ny, nz)


@wp.kernel
def cell_type_to_level_kernel(cell_type: wp.array3d[wp.int32], level_type: wp.array[wp.uint8]):
    i, j, k = wp.tid()
    level_type[flat_index(i, j, k, cell_type.shape[1], cell_type.shape[2])] = wp.uint8(cell_type[i, j, k])


def cell_type_to_level(cell_type, level_type):
    """Copies the grid's int32 cell types into the flat byte array of multigrid level 0."""
    wp.launch(cell_type_to_level_kernel, dim=cell_type.shape, inputs=[cell_type], outputs=[level_type],
              device=level_type.device)


@wp.kernel
def level_diag_kernel(nx: int, ny: int, nz: int, level_type: wp.array[wp.uint8], diag: wp.array[wp.uint8]):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, ny, nz)
    d = 0
    if int(level_type[c]) == FLUID:
        d = (
            open_neighbour(level_type, i - 1, j, k, nx, ny, nz)
            + open_neighbour(level_type, i + 1, j, k, nx, ny, nz)
            + open_neighbour(level_type, i, j - 1, k, nx, ny, nz)
            + open_neighbour(level_type, i, j + 1, k, nx, ny, nz)
            + open_neighbour(level_type, i, j, k - 1, nx, ny, nz)
            + open_neighbour(level_type, i, j, k + 1, nx, ny, nz)
        )
    diag[c] = wp.uint8(d)


def level_diag(shape, level_type, diag):
    """diag = number of in-domain non-solid neighbours of each FLUID cell (0 for the others)."""
    nx, ny, nz = shape
    wp.launch(level_diag_kernel, dim=shape, inputs=[nx, ny, nz, level_type], outputs=[diag], device=diag.device)


@wp.kernel
def active_rows_kernel(ny: int, nz: int, diag: wp.array[wp.uint8], rows: wp.array[wp.uint8]):
    i, j, k = wp.tid()
    row = i * ny + j
    # Concurrent writers all store 1, so the race is benign.
    if diag[row * nz + k] != wp.uint8(0):
        rows[row] = wp.uint8(1)


def active_rows(shape, diag, rows):
    """rows[i * ny + j] = 1 where row (i, j, :) holds an active cell, else 0: the kernels that sweep
    a level skip the other rows without reading their ``diag``."""
    nx, ny, nz = shape
    rows.zero_()
    wp.launch(active_rows_kernel, dim=shape, inputs=[ny, nz, diag], outputs=[rows], device=rows.device)


@wp.kernel
def divergence_rhs_kernel(
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    pressure: wp.array[float],
):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, face_v.shape[1] - 1, face_w.shape[2] - 1)
    b = 0.0
    if diag[c] != wp.uint8(0):
        div = (face_u[i + 1, j, k] - face_u[i, j, k]) + (face_v[i, j + 1, k] - face_v[i, j, k]) + (
            face_w[i, j, k + 1] - face_w[i, j, k]
        )
        b = -div
    rhs[c] = b
    pressure[c] = 0.0


def divergence_rhs(shape, face_u, face_v, face_w, diag, rhs, pressure):
    """rhs = -(sum of outgoing face velocities) on active cells, 0 elsewhere; resets the pressure to 0."""
    wp.launch(divergence_rhs_kernel, dim=shape, inputs=[face_u, face_v, face_w, diag], outputs=[rhs, pressure],
              device=rhs.device)


@wp.kernel
def divergence_kernel(
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    cell_type: wp.array3d[wp.int32],
    div: wp.array3d[float],
):
    i, j, k = wp.tid()
    d = 0.0
    if cell_type[i, j, k] == FLUID:
        d = (face_u[i + 1, j, k] - face_u[i, j, k]) + (face_v[i, j + 1, k] - face_v[i, j, k]) + (
            face_w[i, j, k + 1] - face_w[i, j, k]
        )
    div[i, j, k] = d


def divergence(cell_type, face_u, face_v, face_w, div):
    """div = sum of outgoing face velocities (m/s, dx folded) of every FLUID cell, 0 elsewhere."""
    wp.launch(divergence_kernel, dim=cell_type.shape, inputs=[face_u, face_v, face_w, cell_type], outputs=[div],
              device=div.device)


@wp.kernel
def laplacian_kernel(
    nx: int,
    ny: int,
    nz: int,
    diag: wp.array[wp.uint8],
    x: wp.array[float],
    y: wp.array[float],
    alpha: float,
    beta: float,
    z: wp.array[float],
):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, ny, nz)
    r = alpha * laplacian_at(x, diag, i, j, k, nx, ny, nz)
    if beta != 0.0:
        r += beta * y[c]
    z[c] = r


def laplacian(shape, diag, x, y, alpha, beta, z):
    """z = alpha * A x + beta * y with the matrix-free operator A of this module (y may alias z)."""
    nx, ny, nz = shape
    wp.launch(laplacian_kernel, dim=shape, inputs=[nx, ny, nz, diag, x, y, float(alpha), float(beta)],
              outputs=[z], device=z.device)


@wp.func
def gradient_face(cell_type: wp.array3d[wp.int32], pressure: wp.array3d[float], i0: int, j0: int, k0: int,
                  i1: int, j1: int, k1: int):
    """p_right - p_left across the face between cells 0 (left) and 1 (right), or 0 if the face is not updated."""
    t0 = cell_type[i0, j0, k0]
    t1 = cell_type[i1, j1, k1]
    if t0 == SOLID or t1 == SOLID:
        return 0.0
    if t0 != FLUID and t1 != FLUID:
        return 0.0
    return pressure[i1, j1, k1] - pressure[i0, j0, k0]


@wp.kernel
def subtract_gradient_kernel(
    cell_type: wp.array3d[wp.int32],
    pressure: wp.array3d[float],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
):
    i, j, k = wp.tid()
    nx = cell_type.shape[0]
    ny = cell_type.shape[1]
    nz = cell_type.shape[2]
    if i > 0 and i < nx and j < ny and k < nz:
        face_u[i, j, k] = face_u[i, j, k] - gradient_face(cell_type, pressure, i - 1, j, k, i, j, k)
    if j > 0 and j < ny and i < nx and k < nz:
        face_v[i, j, k] = face_v[i, j, k] - gradient_face(cell_type, pressure, i, j - 1, k, i, j, k)
    if k > 0 and k < nz and i < nx and j < ny:
        face_w[i, j, k] = face_w[i, j, k] - gradient_face(cell_type, pressure, i, j, k - 1, i, j, k)


def subtract_gradient(cell_type, pressure, face_u, face_v, face_w):
    """u_f -= p_right - p_left on every interior face between two non-solid cells, one of them FLUID.

    Domain-wall faces and faces next to a SOLID cell keep their (solid) velocity.
    """
    nx, ny, nz = cell_type.shape
    wp.launch(subtract_gradient_kernel, dim=(nx + 1, ny + 1, nz + 1), inputs=[cell_type, pressure],
              outputs=[face_u, face_v, face_w], device=face_u.device)
