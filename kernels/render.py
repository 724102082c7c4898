"""Preview render (Kim & Kim 2022, Eq 13): particles alpha-blended into a W x H image.

Each particle projects with P like the maps (Eq 1-2): x' = P (x, 1), pixel
(W (1/2 + x'/2w), H (1/2 + y'/2w)); particles with w <= 0 or z'/w outside [-1, 1] (behind the
camera, before near or past far) are skipped. The particle updates the 3x3 pixels around the one
it falls in, c <- a c_p + (1 - a) c (Eq 13), water (0.8, 0.5, 0.3) first, then foam (1, 1, 1),
alpha a = 0.07.

Blending in arrival order would make the image depend on the scheduling of atomics. For a
constant alpha and colour, k blends give c_p + (1 - a)^k (c_0 - c_p) whatever their order, so a
pass counts the hits per pixel per colour class with integer atomics and a second pass composes
background -> k_water water blends -> k_foam foam blends: the image is deterministic.
Image rows run top to bottom (row 0 is y_p = H), the orientation of a PNG.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def count_hits_kernel(
    x: wp.array[wp.vec3],
    count: wp.array[wp.int32],
    P: wp.mat44,
    hits: wp.array2d[wp.int32],
):
    i = wp.tid()
    if i >= count[0]:
        return
    height = hits.shape[0]
    width = hits.shape[1]
    p = P * wp.vec4(x[i][0], x[i][1], x[i][2], 1.0)
    w = p[3]
    if w <= 0.0:
        return
    if p[2] < -w or p[2] > w:
        return
    xp = float(width) * (0.5 + 0.5 * p[0] / w)
    yp = float(height) * (0.5 + 0.5 * p[1] / w)
    if xp < -1.0 or xp >= float(width) + 1.0 or yp < -1.0 or yp >= float(height) + 1.0:
        return
    px = int(wp.floor(xp))
    row = height - 1 - int(wp.floor(yp))
    for dr in range(-1, 2):
        for dc in range(-1, 2):
            r = row + dr
            c = px + dc
            if r >= 0 and r < height and c >= 0 and c < width:
                wp.atomic_add(hits, r, c, 1)


def count_hits(x, count, P, hits) -> None:
    """Add to ``hits`` (H, W) int32 the 3x3 footprints of the first ``count[0]`` points of ``x``."""
    if x.shape[0] == 0:
        return
    wp.launch(count_hits_kernel, dim=x.shape[0], inputs=[x, count, P], outputs=[hits], device=hits.device)


@wp.kernel
def compose_kernel(
    hits_water: wp.array2d[wp.int32],
    hits_foam: wp.array2d[wp.int32],
    background: wp.vec3,
    color_water: wp.vec3,
    color_foam: wp.vec3,
    alpha: float,
    rgb: wp.array3d[wp.uint8],
):
    r, c = wp.tid()
    keep = 1.0 - alpha
    col = background
    col = color_water + (col - color_water) * wp.pow(keep, float(hits_water[r, c]))
    col = color_foam + (col - color_foam) * wp.pow(keep, float(hits_foam[r, c]))
    for k in range(3):
        rgb[r, c, k] = wp.uint8(int(wp.clamp(col[k], 0.0, 1.0) * 255.0 + 0.5))


def compose(hits_water, hits_foam, background, color_water, color_foam, alpha: float, rgb) -> None:
    """Blend water then foam over ``background`` by the hit counts into ``rgb`` (H, W, 3) uint8."""
    if hits_water.size == 0:
        return
    wp.launch(
        compose_kernel,
        dim=hits_water.shape,
        inputs=[hits_water, hits_foam, wp.vec3(*background), wp.vec3(*color_water), wp.vec3(*color_foam), float(alpha)],
        outputs=[rgb],
        device=rgb.device,
    )
