from sb3_apple.ppo.apple_ppo import ApplePPO
from sb3_apple.ppo.policies import ApplePPOPolicy

__all__ = ["ApplePPO", "ApplePPOPolicy"]
