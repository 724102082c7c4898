"""User-facing errors of foam_warp (defined in ``foam_warp.scene.errors``)."""
from .scene.errors import DeviceError, SceneError, UserError

__all__ = ["UserError", "SceneError", "DeviceError"]
