"""Controllers for tenseg-gym: scripted policies (LQG, LQR, PD, zero, random) and
stable-baselines3 training / evaluation on raw readings, true state or estimates."""

from .evaluate import evaluate, make_policy_and_env
from .policies import (
    LQRPolicy,
    PDShapePolicy,
    Policy,
    RandomPolicy,
    SB3Policy,
    ZeroPolicy,
    lqr_gain,
)

__all__ = [
    "LQRPolicy",
    "PDShapePolicy",
    "Policy",
    "RandomPolicy",
    "SB3Policy",
    "ZeroPolicy",
    "evaluate",
    "lqr_gain",
    "make_policy_and_env",
]
