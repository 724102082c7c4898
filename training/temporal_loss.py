"""The training objective of a temporal denoiser and the convergence rule of training runs.

``window_loss``: a batch of windows of T consecutive frames (oldest first) of one crop. Frame 0 is
denoised without a previous frame (what the network sees on a run's first frame and after a
cut); frame t > 0 on the network's own refined maps of frame t - 1, gradients flowing through
the whole window (the network learns to use, and to produce, maps worth carrying forward). The
loss is the mean over the window of

    Eq 7 (the residual MSE against the adaptive-filter target, ``model.residual_loss``)
    + w * mean((D*_t - D*_{t-1})^2 + (Z*_t - Z*_{t-1})^2) / 2,

the change in residual units (D in d_scale * res_scale_d, Z in the frame's depth std times
res_scale_z) over nodes covered in both frames, for t > 0. The second term is the flicker of the
paper's Fig 25 (frame-difference variance), which a per-frame loss cannot lower below its
target's: the target (Eq 6) is a function of one frame's noisy maps and flickers with them.

``flat_since``: the stopping rule, true once the validation losses of the last fifth of the steps
(at least 4 validations) lie within a fraction ``tolerance`` of each other (max / min - 1).
"""
from __future__ import annotations

import torch

from foam_warp.denoise.model import apply_residual, normalize_maps, residual_loss, residual_target


def window_loss(model, config, maps: torch.Tensor, zs: torch.Tensor, amp: bool, temporal_weight: float):
    """(mean loss, sum of squared errors, number of terms) of windows maps (B, T, 5, p, p) with
    their frames' depth statistics zs (B, T, 2); see the module docstring."""
    B, T = maps.shape[:2]
    prev = None
    valid = torch.ones(B, 1, 1, device=maps.device)
    total = maps.new_zeros(())
    count = maps.new_zeros(())
    for t in range(T):
        D, Z, M, tD, tZ = maps[:, t].unbind(1)
        z_stats = (zs[:, t, 0].view(-1, 1, 1), zs[:, t, 1].view(-1, 1, 1).clamp_min(config.z_eps))
        norm = normalize_maps(config, D, Z, M, z_stats, prev)
        r_true = residual_target(config, norm, D, Z, tD, tZ)
        with torch.autocast(maps.device.type, dtype=torch.bfloat16, enabled=amp):
            r_pred = model(norm.x).float()
        loss = residual_loss(r_pred, r_true, norm.covered)
        Ds, Zs = apply_residual(config, norm, D, Z, r_pred)
        if prev is not None and temporal_weight > 0.0:
            both = norm.covered & torch.isfinite(prev[1])
            dd = (Ds - prev[0]) / (config.d_scale * config.res_scale_d)
            dz = (torch.where(both, Zs, 0.0) - torch.where(both, prev[1], 0.0)) / (norm.z_std * config.res_scale_z)
            w = both.to(dd.dtype)
            change = ((dd * dd + dz * dz) * w).sum() / (2.0 * w.sum()).clamp_min(1.0)
            loss = loss + temporal_weight * change
        n = 2.0 * norm.covered.sum()
        total = total + loss * n.clamp_min(1.0)
        count = count + n
        prev = (Ds, Zs, valid)
    mean = total / count.clamp_min(1.0)
    return mean, total.detach(), count


def flat_since(history: list[dict], tolerance: float) -> bool:
    """True when the validation losses over the last fifth of the steps vary by at most
    ``tolerance`` (max / min - 1), with at least 4 validations in that span."""
    vals = [(h["step"], h["val_loss"]) for h in history if h.get("val_loss") is not None]
    if not vals or vals[-1][0] <= 0:
        return False
    last = vals[-1][0]
    window = [v for s, v in vals if s >= last - last / 5.0]
    return len(window) >= 4 and min(window) > 0 and max(window) / min(window) - 1.0 <= tolerance
