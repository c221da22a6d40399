from sb3_apple.sac.apple_sac import AppleSAC
from sb3_apple.sac.policies import AppleSACPolicy

__all__ = ["AppleSAC", "AppleSACPolicy"]
