"""foam_warp.scene"""
