"""How an expert is trained (``r2bc expert train``): MAPPO's settings, without importing BenchMARL (the expert
extra), so that the command line can show them and check them before the training starts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class MappoSettings:
    frames: int = 1_200_000
    """Total environment frames to train for."""
    frames_per_iter: int = 6000
    n_envs: int = 60
    epochs: int = 10
    minibatch_size: int = 1000
    lr: float = 3e-4
    hidden: tuple = (256, 256)
    entropy_coef: float = 0.0
    gamma: float = 0.99
    lmbda: float = 0.9
    eval_every: int = 5
    """Iterations between two validation scores of the exported actor."""
    seed: int = 0
    init_from_heuristic: bool = False
    """Start MAPPO's actor from a behavior-cloned copy of VMAS's heuristic (then train on the true reward).
    For transport, where the 50-kg package never moves under random actions and plain MAPPO stays at ~0."""
    heuristic_gain: float = 1.0
    """The clone's labels are the heuristic's actions times this gain, clipped to [-0.97, 0.97]. VMAS's
    transport heuristic drives at 0.95 of the unit force, and doubling it pushes the package faster
    (measured: return 5.95 against 4.25 on the evaluation episodes)."""
    init_from: Optional[str] = None
    """Start MAPPO's actor from this r2bc expert checkpoint (e.g. to continue with other settings after a
    training whose BenchMARL folder is gone). The critic starts fresh."""
    init_std: float = 0.4
    """Exploration scale (pre-tanh) of the Gaussian when the actor is initialised from a clone or checkpoint."""
    start_std: Optional[float] = None
    """Exploration scale (pre-tanh) of the Gaussian at the start of a training from scratch (None: BenchMARL's 1).
    A policy trained with a wide Gaussian can come to work through its noise, and its mean action, the one r2bc
    keeps, then does far worse than what MAPPO trained; a narrower start keeps the two close."""

    def __post_init__(self):
        if self.init_from_heuristic and self.init_from:
            raise ValueError("give either init_from_heuristic or init_from, not both")
