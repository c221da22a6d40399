from sb3_apple.crossq.apple_crossq import AppleCrossQ
from sb3_apple.crossq.policies import AppleCrossQPolicy

__all__ = ["AppleCrossQ", "AppleCrossQPolicy"]
