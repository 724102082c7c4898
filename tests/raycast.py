"""Exact ray-cast depth maps (float64) of analytic surfaces on a Camera's node lattice: the
references the curvature tests compare against."""
import numpy as np


def node_rays(cam):
    """The eye and, per node (Ny*Nx, 3), the ray direction scaled so that view depth = t."""
    nx, ny = cam.nodes
    gi, gj = np.meshgrid(np.arange(nx), np.arange(ny))
    xp, yp = (gi * cam.spacing).ravel(), (gj * cam.spacing).ravel()
    w1 = cam.depth_scale * 1.0 + cam.depth_offset
    p1 = cam.unproject_points(xp, yp, np.full(xp.shape, w1))  # the points at view depth 1 m
    eye = np.asarray(cam.position, np.float64)
    return eye, p1 - eye


def _depth_map(cam, eye, d, t, hit):
    """(z' with inf where missed (Ny, Nx), hit (Ny, Nx), world points (Ny, Nx, 3))."""
    nx, ny = cam.nodes
    hit = hit & (t > 0.0)
    t = np.where(hit, t, 1.0)
    zp = np.where(hit, cam.depth_scale * t + cam.depth_offset, np.inf).reshape(ny, nx)
    return zp, hit.reshape(ny, nx), (eye + t[:, None] * d).reshape(ny, nx, 3)


def sphere_depth_map(cam, centre, radius, back=False):
    """The sphere's front (convex towards the camera) or, with ``back``, its concave inner side."""
    eye, d = node_rays(cam)
    oc = eye - np.asarray(centre, np.float64)
    a = np.sum(d * d, axis=1)
    b = 2 * np.sum(d * oc, axis=1)
    c = np.sum(oc * oc) - radius**2
    disc = b * b - 4 * a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    t = (-b + sq) / (2 * a) if back else (-b - sq) / (2 * a)
    return _depth_map(cam, eye, d, t, disc > 0)


def plane_depth_map(cam, point, normal):
    """The plane through ``point`` with ``normal``."""
    eye, d = node_rays(cam)
    n = np.asarray(normal, np.float64)
    dn = d @ n
    safe = np.where(np.abs(dn) > 1e-12, dn, 1.0)
    t = (np.asarray(point, np.float64) - eye) @ n / safe
    return _depth_map(cam, eye, d, t, np.abs(dn) > 1e-12)


def cylinder_depth_map(cam, point, axis, radius):
    """The front of the infinite cylinder of ``radius`` around the line through ``point`` along
    ``axis`` (mean curvature 1 / (2 radius))."""
    eye, d = node_rays(cam)
    u = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    oc = eye - np.asarray(point, np.float64)
    dp = d - np.outer(d @ u, u)
    op = oc - (oc @ u) * u
    a = np.sum(dp * dp, axis=1)
    b = 2 * dp @ op
    c = op @ op - radius**2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    return _depth_map(cam, eye, d, t, disc > 0)
