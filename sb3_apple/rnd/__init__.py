from sb3_apple.rnd.apple_rnd import AppleRandomActions, AppleRandomActionsSAC, AppleRND, AppleRNDSAC

__all__ = ["AppleRND", "AppleRNDSAC", "AppleRandomActions", "AppleRandomActionsSAC"]
