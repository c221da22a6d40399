from sb3_apple.grid.apple_grid import AppleGrid

__all__ = ["AppleGrid"]
