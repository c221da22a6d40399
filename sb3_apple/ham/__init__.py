from sb3_apple.ham.ham import HAM
from sb3_apple.ham.policies import HAMPolicy

__all__ = ["HAM", "HAMPolicy"]
