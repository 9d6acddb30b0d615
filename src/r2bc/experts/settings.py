"""How an expert is trained (``r2bc expert train``): MAPPO's settings, without importing BenchMARL (the expert
extra), so that the command line can show them and check them before the training starts. The settings a person
may change are options (r2bc.options): ``r2bc expert train``'s flags are made from this record."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from r2bc.options import option


@dataclass
class MappoSettings:
    """MAPPO (BenchMARL)"""

    frames: int = option(1_200_000, "environment frames to train for")
    frames_per_iter: int = option(6000, "frames per MAPPO iteration")
    n_envs: int = option(60, "environments collected in parallel")
    epochs: int = 10
    minibatch_size: int = option(1000, "MAPPO minibatch")
    lr: float = option(3e-4, "learning rate")
    hidden: tuple = (256, 256)
    entropy_coef: float = option(0.0, "entropy bonus")
    gamma: float = 0.99
    lmbda: float = 0.9
    eval_every: int = 5
    """Iterations between two validation scores of the exported actor."""
    seed: int = option(0, "MAPPO's seed")
    init_from_heuristic: bool = option(False, "start the actor from a clone of VMAS's heuristic (transport)")
    """Start MAPPO's actor from a behavior-cloned copy of VMAS's heuristic (then train on the true reward).
    For transport, where the 50-kg package never moves under random actions and plain MAPPO stays at ~0."""
    heuristic_gain: float = option(1.0, "scale the heuristic's actions in the clone (with --init-from-heuristic)")
    """The clone's labels are the heuristic's actions times this gain, clipped to [-0.97, 0.97]. VMAS's
    transport heuristic drives at 0.95 of the unit force, and doubling it pushes the package faster
    (measured: return 5.95 against 4.25 on the evaluation episodes)."""
    init_from: Optional[str] = option(None, "start the actor from this expert checkpoint (.pt)")
    """Start MAPPO's actor from this r2bc expert checkpoint (e.g. to continue with other settings after a
    training whose BenchMARL folder is gone). The critic starts fresh."""
    init_std: float = option(0.4, "exploration scale when starting from a clone or a checkpoint")
    """Exploration scale (pre-tanh) of the Gaussian when the actor is initialised from a clone or checkpoint."""
    start_std: Optional[float] = option(None, "exploration scale at the start of a training from scratch (default: "
                                              "BenchMARL's 1)")
    """Exploration scale (pre-tanh) of the Gaussian at the start of a training from scratch (None: BenchMARL's 1).
    A policy trained with a wide Gaussian can come to work through its noise, and its mean action, the one r2bc
    keeps, then does far worse than what MAPPO trained; a narrower start keeps the two close."""

    def __post_init__(self):
        if self.init_from_heuristic and self.init_from:
            raise ValueError("give either init_from_heuristic or init_from, not both")
