from sb3_apple.rnd.apple_rnd import AppleRND

__all__ = ["AppleRND"]
