"""foam_warp.sim"""
