"""foam_warp.io"""
