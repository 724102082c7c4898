"""foam_warp.denoise"""
