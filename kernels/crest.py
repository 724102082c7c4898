"""Curvature at a crest's scale: the emission's curvature criterion (Eq 12, kernels/marching_squares.py).

``crest_curvature`` is the mean curvature of the denoised depth Z* over a fixed world radius R
(``CREST_SCALE``), not one node apart as F* of Eq 11 (kernels/curvature.py) is: a quadric height
field fitted by least squares, in exact view space, to the nodes of two rings (R, R/2) around a
node, and its mean curvature with the slope terms. A tilted plane reads 0 and a sphere 1/rho
wherever it is seen; tests/test_crest_curvature.py checks both against ray-cast surfaces.
The functions compile inside the module that calls them (marching_squares), with its options.
"""
import warp as wp

from .curvature import continuous, node_point

CREST_SCALE = 0.1
"""R (m): the radius over which ``crest_curvature`` fits the surface, the scale of a crest. It is
coarser than the particles' bumps (which a fine map resolves and a coarse one does not) and than
the blobs a 32-cell grid's surface breaks into, so the criterion changes neither with the screen
nor with the grid resolution (benchmarks/foam_defaults.py measures it: with the ramp
``foam.curvature`` = [0, 0.5] 1/m the dam break's foam emitted in 0.6 s changes by 24% from grid
32 to 64 at R = 10 cm, 20% at 7.5 cm, but from straight above by 23% at 10 cm and 28% at 7.5 cm,
39% at 5 cm; screens 200x150 / 400x300 by 0.9% at 10 cm, 13% at 5 cm)."""
MAX_RING_NODES = wp.constant(48.0)
"""Largest ring radius (nodes): near the camera R spans many nodes; the cost is 2 RING_SAMPLES
reads whatever the radius, and 48 nodes keep R = 10 cm on a 400x300 map with a 45 degree field
of view wherever the surface is over 1 m from the camera (every shipped scene's water)."""
RING_SAMPLES = wp.constant(16)
MIN_PIVOT = wp.constant(1.0e-4)

vec6 = wp.types.vector(length=6, dtype=float)
mat66 = wp.types.matrix(shape=(6, 6), dtype=float)


@wp.func
def solve6(a: mat66, b: vec6):
    """x with a x = b for a symmetric positive definite ``a`` (Cholesky), and whether every pivot
    exceeded MIN_PIVOT times the largest diagonal entry (False: the samples do not span a quadric)."""
    scale = float(0.0)
    for r in range(6):
        scale = wp.max(scale, a[r, r])
    l = mat66()
    ok = scale > 0.0
    for c in range(6):
        d = a[c, c]
        for k in range(c):
            d -= l[c, k] * l[c, k]
        if d <= MIN_PIVOT * scale:
            ok = False
            d = scale
        l[c, c] = wp.sqrt(d)
        for r in range(c + 1, 6):
            s = a[r, c]
            for k in range(c):
                s -= l[r, k] * l[c, k]
            l[r, c] = s / l[c, c]
    y = vec6()
    for r in range(6):
        s = b[r]
        for k in range(r):
            s -= l[r, k] * y[k]
        y[r] = s / l[r, r]
    x = vec6()
    for rr in range(6):
        r = 5 - rr
        s = y[r]
        for k in range(r + 1, 6):
            s -= l[k, r] * x[k]
        x[r] = s / l[r, r]
    return x, ok


@wp.func
def crest_curvature(
    depth_f: wp.array2d[float], mask: wp.array2d[float], j: int, i: int,
    depth_scale: float, depth_offset: float, inv_fx: float, inv_fy: float, scale: float,
):
    """Mean curvature (1/m, > 0 convex towards the camera) of the surface Z* over the radius
    ``scale`` around node (j, i), exact for any surface that is a quadric height field w(x, y)
    over the image plane. The covered, continuous nodes nearest to two rings of R and R/2 around
    the node and the node itself are lifted to view space (``node_point``: exact perspective), a
    quadric w = c0 + p x + q y + (a x^2 + 2 b x y + c y^2) / 2 is fitted to them by least squares
    and H = ((1 + q^2) a - 2 p q b + (1 + p^2) c) / (2 (1 + p^2 + q^2)^(3/2)). A tilted plane reads
    0, a sphere of radius rho 1/rho wherever it is seen. 0 where fewer than half of either ring is
    covered and within 2 R of the node's depth, or the samples do not span a quadric."""
    nx = mask.shape[1]
    ny = mask.shape[0]
    z0 = depth_f[j, i]
    w0 = (z0 - depth_offset) / depth_scale
    footprint = 2.0 * wp.max(w0, 1.0e-6) * inv_fx / float(nx)
    r = wp.clamp(scale / footprint, 2.0, float(MAX_RING_NODES))
    radius = r * footprint
    jump = 2.0 * radius * depth_scale  # continuity: within 2 R of the node's depth, in z' units
    p0 = node_point(w0, i, j, nx, ny, inv_fx, inv_fy)
    # Normal equations of the fit from moments: with phi = (1, x, y, x^2/2, xy, y^2/2), a = sum
    # phi phi^T holds the 15 moments sum x^m y^n (m + n <= 4) and b = sum phi w the 6 of w.
    m00 = float(1.0)  # the node itself: x = y = 0, height 0
    m10 = float(0.0)
    m01 = float(0.0)
    m20 = float(0.0)
    m11 = float(0.0)
    m02 = float(0.0)
    m30 = float(0.0)
    m21 = float(0.0)
    m12 = float(0.0)
    m03 = float(0.0)
    m40 = float(0.0)
    m31 = float(0.0)
    m22 = float(0.0)
    m13 = float(0.0)
    m04 = float(0.0)
    b = vec6()
    counts = wp.vec2(0.0, 0.0)
    samples = int(RING_SAMPLES)  # a variable bound keeps the loop a loop: unrolled, its 32 copies
    # took marching_squares 13 s to compile for the CPU and 19 s for CUDA (now 1.4 s and 0.5 s)
    cos_step = wp.cos(2.0 * wp.pi / float(RING_SAMPLES))
    sin_step = wp.sin(2.0 * wp.pi / float(RING_SAMPLES))
    for ring in range(2):
        rr = r * (1.0 - 0.5 * float(ring))
        ox = rr  # (ox, oy): the ring's k-th point, turned by 2 pi / RING_SAMPLES a sample
        oy = float(0.0)
        for k in range(samples):
            ii = i + int(wp.round(ox))
            jj = j + int(wp.round(oy))
            turned = ox * cos_step - oy * sin_step
            oy = ox * sin_step + oy * cos_step
            ox = turned
            if continuous(depth_f, mask, ii, jj, z0, jump):
                w = (depth_f[jj, ii] - depth_offset) / depth_scale
                d = (node_point(w, ii, jj, nx, ny, inv_fx, inv_fy) - p0) / radius
                x = d[0]
                y = d[1]
                xx = x * x
                xy = x * y
                yy = y * y
                m00 += 1.0
                m10 += x
                m01 += y
                m20 += xx
                m11 += xy
                m02 += yy
                m30 += xx * x
                m21 += xx * y
                m12 += x * yy
                m03 += yy * y
                m40 += xx * xx
                m31 += xx * xy
                m22 += xx * yy
                m13 += xy * yy
                m04 += yy * yy
                b += vec6(1.0, x, y, 0.5 * xx, xy, 0.5 * yy) * d[2]
                counts[ring] = counts[ring] + 1.0
    a = mat66(
        m00, m10, m01, 0.5 * m20, m11, 0.5 * m02,
        m10, m20, m11, 0.5 * m30, m21, 0.5 * m12,
        m01, m11, m02, 0.5 * m21, m12, 0.5 * m03,
        0.5 * m20, 0.5 * m30, 0.5 * m21, 0.25 * m40, 0.5 * m31, 0.25 * m22,
        m11, m21, m12, 0.5 * m31, m22, 0.5 * m13,
        0.5 * m02, 0.5 * m12, 0.5 * m03, 0.25 * m22, 0.5 * m13, 0.25 * m04,
    )
    half = 0.5 * float(RING_SAMPLES)
    if counts[0] < half or counts[1] < half:
        return 0.0
    fit, ok = solve6(a, b)
    if not ok:
        return 0.0
    p = fit[1]
    q = fit[2]
    g = 1.0 + p * p + q * q
    return ((1.0 + q * q) * fit[3] - 2.0 * p * q * fit[4] + (1.0 + p * p) * fit[5]) / (2.0 * radius * g * wp.sqrt(g))
