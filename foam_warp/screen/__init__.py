"""foam_warp.screen"""
