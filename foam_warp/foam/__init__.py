"""foam_warp.foam"""
