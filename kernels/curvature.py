"""Screen-space mean curvature of a depth map, with optional curvature flow (Kim & Kim 2022, Eq 11).

After van der Laan, Green & Sainz 2009 ("Screen Space Fluid Rendering with Curvature
Flow", I3D): the depth map is read as a surface seen through the projection, its normals
come from finite differences of the map and the mean curvature is half the divergence of
the unit normal. Two choices differ from their paper, both to get the curvature in world
units (1/m) that the candidate threshold beta is applied to:

- **Depth.** The maps store z' (clip-space z before division, Eq 2), an affine function of
  the view depth w; ``view_depth_kernel`` converts it exactly, ``w = (z' - offset)/scale``,
  so lengths are metres.
- **Geometry.** Node (i, j) lies on the ray through NDC ``(2i/Nx - 1, 2j/Ny - 1)`` (pixel
  (i h, j h) of a W = Nx h wide screen), so its view-space point is
  ``p = w ((2i/Nx - 1)/Fx, (2j/Ny - 1)/Fy, 1)`` with the projection's focal lengths
  ``Fx = projection[0, 0]``, ``Fy = projection[1, 1]`` (one node step moves the ray by
  ``Cx = 2/(Nx Fx)``, vdL's ``2/(V_x F_x)`` for a map sampled every h pixels). The
  tangents ``T_x = dp/di``, ``T_y = dp/dj`` are central differences of these points and
  the normal is ``n = normalize(T_y x T_x)``; vdL drop the terms of T that involve the
  ray direction (a small-angle approximation), which we keep. With the first fundamental
  form ``E = T_x.T_x, F = T_x.T_y, G = T_y.T_y`` the surface divergence of n is
  ``(G T_x.n_x - F (T_x.n_y + T_y.n_x) + E T_y.n_y) / (EG - F^2)`` with n_x, n_y central
  differences of the normals, and ``H = div(n) / 2``.

**Sign convention.** n points towards the camera, so H > 0 where the surface is convex
towards the camera (a crest, a droplet's front, a sphere of radius R gives H = +1/R) and
H < 0 where it is concave (a trough).

**Discontinuities.** A neighbour takes part in a difference only if it is covered and its
view depth differs from the node's by at most ``max_slope`` node footprints (the footprint
is ``Cx w`` along i, ``Cy w`` along j); with one valid neighbour the difference is
one-sided, with none the depth derivative along that axis is taken as zero (vdL's
boundary condition) and the normal derivative as zero. Uncovered nodes get H = 0.

**Curvature flow** (Eq 11, ``dz/dt = H``): ``curvature_flow_kernel`` moves each covered
node's view depth by ``rate * (Cx w)(Cy w) * H``, an explicit step scaled to the node's
footprint, stable for ``rate <= 0.5``; it smooths (H > 0 pushes a crest away from the
camera).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def node_point(w: float, i: int, j: int, nx: int, ny: int, inv_fx: float, inv_fy: float):
    """View-space point (x right, y up, z = view depth forward; m) of node (i, j) at view depth w."""
    return w * wp.vec3((2.0 * float(i) / float(nx) - 1.0) * inv_fx, (2.0 * float(j) / float(ny) - 1.0) * inv_fy, 1.0)


@wp.func
def continuous(depth: wp.array2d[float], mask: wp.array2d[float], i: int, j: int, w: float, jump: float):
    """True where node (i, j) is in the map, covered, and within ``jump`` of depth w (view depths in
    m, or clip depths z', which are linear in them, with ``jump`` in the same units)."""
    if i < 0 or j < 0 or i >= mask.shape[1] or j >= mask.shape[0]:
        return False
    if mask[j, i] == 0.0:
        return False
    return wp.abs(depth[j, i] - w) <= jump


@wp.func
def node_tangent(
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    i: int,
    j: int,
    di: int,
    dj: int,
    inv_fx: float,
    inv_fy: float,
    jump: float,
):
    """dp/di (di=1) or dp/dj (dj=1) at node (i, j): central, one-sided, or at constant depth."""
    nx = mask.shape[1]
    ny = mask.shape[0]
    w = depth[j, i]
    p = node_point(w, i, j, nx, ny, inv_fx, inv_fy)
    plus = continuous(depth, mask, i + di, j + dj, w, jump)
    minus = continuous(depth, mask, i - di, j - dj, w, jump)
    t = node_point(w, i + di, j + dj, nx, ny, inv_fx, inv_fy) - p
    if plus and minus:
        t = 0.5 * (node_point(depth[j + dj, i + di], i + di, j + dj, nx, ny, inv_fx, inv_fy)
                   - node_point(depth[j - dj, i - di], i - di, j - dj, nx, ny, inv_fx, inv_fy))
    elif plus:
        t = node_point(depth[j + dj, i + di], i + di, j + dj, nx, ny, inv_fx, inv_fy) - p
    elif minus:
        t = p - node_point(depth[j - dj, i - di], i - di, j - dj, nx, ny, inv_fx, inv_fy)
    return t


@wp.func
def normal_derivative(
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    normal: wp.array2d[wp.vec3],
    i: int,
    j: int,
    di: int,
    dj: int,
    jump: float,
):
    """dn/di or dn/dj at node (i, j) with the same neighbour rule as the tangents (zero with none)."""
    w = depth[j, i]
    plus = continuous(depth, mask, i + di, j + dj, w, jump)
    minus = continuous(depth, mask, i - di, j - dj, w, jump)
    d = wp.vec3(0.0, 0.0, 0.0)
    if plus and minus:
        d = 0.5 * (normal[j + dj, i + di] - normal[j - dj, i - di])
    elif plus:
        d = normal[j + dj, i + di] - normal[j, i]
    elif minus:
        d = normal[j, i] - normal[j - dj, i - di]
    return d


@wp.kernel
def view_depth_kernel(
    depth_clip: wp.array2d[float],
    mask: wp.array2d[float],
    depth_scale: float,
    depth_offset: float,
    depth_view: wp.array2d[float],
):
    j, i = wp.tid()
    if mask[j, i] == 0.0:
        depth_view[j, i] = wp.inf
    else:
        depth_view[j, i] = (depth_clip[j, i] - depth_offset) / depth_scale


def view_depth(depth_clip, mask, depth_scale: float, depth_offset: float, depth_view) -> None:
    """View depth w (m) = (z' - depth_offset) / depth_scale of every covered node; +inf elsewhere."""
    wp.launch(view_depth_kernel, dim=mask.shape, inputs=[depth_clip, mask, float(depth_scale), float(depth_offset)],
              outputs=[depth_view], device=mask.device)


@wp.kernel
def surface_normal_kernel(
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    inv_fx: float,
    inv_fy: float,
    max_slope: float,
    normal: wp.array2d[wp.vec3],
):
    j, i = wp.tid()
    if mask[j, i] == 0.0:
        normal[j, i] = wp.vec3(0.0, 0.0, 0.0)
        return
    w = depth[j, i]
    jump_x = max_slope * 2.0 * w * inv_fx / float(mask.shape[1])
    jump_y = max_slope * 2.0 * w * inv_fy / float(mask.shape[0])
    tx = node_tangent(depth, mask, i, j, 1, 0, inv_fx, inv_fy, jump_x)
    ty = node_tangent(depth, mask, i, j, 0, 1, inv_fx, inv_fy, jump_y)
    normal[j, i] = wp.normalize(wp.cross(ty, tx))


def surface_normal(depth_view, mask, inv_fx: float, inv_fy: float, max_slope: float, normal) -> None:
    """Unit view-space normals (towards the camera) of the covered nodes of a view-depth map."""
    wp.launch(surface_normal_kernel, dim=mask.shape, inputs=[depth_view, mask, float(inv_fx), float(inv_fy),
                                                              float(max_slope)],
              outputs=[normal], device=mask.device)


@wp.kernel
def mean_curvature_kernel(
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    normal: wp.array2d[wp.vec3],
    inv_fx: float,
    inv_fy: float,
    max_slope: float,
    curvature: wp.array2d[float],
):
    j, i = wp.tid()
    if mask[j, i] == 0.0:
        curvature[j, i] = 0.0
        return
    w = depth[j, i]
    jump_x = max_slope * 2.0 * w * inv_fx / float(mask.shape[1])
    jump_y = max_slope * 2.0 * w * inv_fy / float(mask.shape[0])
    tx = node_tangent(depth, mask, i, j, 1, 0, inv_fx, inv_fy, jump_x)
    ty = node_tangent(depth, mask, i, j, 0, 1, inv_fx, inv_fy, jump_y)
    nx_ = normal_derivative(depth, mask, normal, i, j, 1, 0, jump_x)
    ny_ = normal_derivative(depth, mask, normal, i, j, 0, 1, jump_y)
    e = wp.dot(tx, tx)
    f = wp.dot(tx, ty)
    g = wp.dot(ty, ty)
    det = e * g - f * f
    div = (g * wp.dot(tx, nx_) - f * (wp.dot(tx, ny_) + wp.dot(ty, nx_)) + e * wp.dot(ty, ny_)) / det
    curvature[j, i] = 0.5 * div


def mean_curvature(depth_view, mask, normal, inv_fx: float, inv_fy: float, max_slope: float, curvature) -> None:
    """Mean curvature H (1/m, > 0 convex towards the camera) of the covered nodes; 0 elsewhere."""
    wp.launch(mean_curvature_kernel, dim=mask.shape,
              inputs=[depth_view, mask, normal, float(inv_fx), float(inv_fy), float(max_slope)],
              outputs=[curvature], device=mask.device)


@wp.kernel
def curvature_flow_kernel(
    depth: wp.array2d[float],
    mask: wp.array2d[float],
    curvature: wp.array2d[float],
    inv_fx: float,
    inv_fy: float,
    rate: float,
    depth_next: wp.array2d[float],
):
    j, i = wp.tid()
    w = depth[j, i]
    if mask[j, i] == 0.0:
        depth_next[j, i] = w
        return
    footprint2 = (2.0 * w * inv_fx / float(mask.shape[1])) * (2.0 * w * inv_fy / float(mask.shape[0]))
    depth_next[j, i] = w + rate * footprint2 * curvature[j, i]


def curvature_flow(depth_view, mask, curvature, inv_fx: float, inv_fy: float, rate: float, depth_next) -> None:
    """One explicit curvature-flow step dz/dt = H (Eq 11) of the view depth, into ``depth_next``."""
    wp.launch(curvature_flow_kernel, dim=mask.shape,
              inputs=[depth_view, mask, curvature, float(inv_fx), float(inv_fy), float(rate)],
              outputs=[depth_next], device=mask.device)
