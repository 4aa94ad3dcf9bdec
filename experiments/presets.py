"""The paper's settings, and the values it leaves open (chosen by sweeps; see README).

Section 6.3: Adam 3e-4, gamma 0.99, buffer 1e5, batch 64, M = 1000, 20 iterations,
hidden layers 50 and 256; Section 6.1: episode limits 1000 / 1000 / 500, 1000 episodes,
5 seeds. Not given by the paper: sigma, the initial beta, blr_every, the warm-up and
dqn's epsilon schedule.
"""

from __future__ import annotations

PAPER_EPISODES = 1000
PAPER_SEEDS = 5

# StaticConfig fields shared by every agent.
STATIC = dict(
    hidden=50,
    feature_dim=256,
    activation="tanh",
    buffer_size=100_000,
    batch_size=64,
    blr_size=1000,
    num_iters=20,
    blr_every=2000,
    warmup=1000,
    eval_episodes=10,
)

# HParams shared by every agent.
HPARAMS = dict(lr=3e-4, gamma=0.99)

# Per agent: the values the paper leaves open.
AGENT_HPARAMS = {
    "ipblr": dict(sigma=1.0, beta=1.0),
    "bdqn": dict(sigma=0.1, beta=100.0),
    "noisynet": dict(),
    "dqn": dict(eps_start=1.0, eps_end=0.01, eps_decay_steps=5_000.0),
}


def defaults(agent: str) -> dict:
    """Every default for ``agent``: static fields and hyperparameters together."""
    return {**STATIC, **HPARAMS, **AGENT_HPARAMS.get(agent, {})}
