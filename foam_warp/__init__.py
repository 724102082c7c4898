"""foam_warp: FLIP liquid and screen-space foam with a denoising CNN, on NVIDIA Warp.

``import foam_warp`` stays light: it imports neither torch, pxr nor OpenEXR.
"""
__version__ = "0.1.0"
