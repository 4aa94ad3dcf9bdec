"""Each agent's defaults for the values the paper leaves open, and where each comes
from.

A key's value is, in this order: the one on the command line; the env's tuned value
(:data:`TUNED`); the agent's preset on that env (:data:`ENV_PRESETS`), then anywhere
(:data:`AGENT_PRESETS`); the agent's own default (its family's option classes, with
``Family.defaults`` over them: bdqn's prior and beta rule). Every key of a preset is
one of the agent's (a shared key, or one of its own groups'): a test checks it.
:data:`TUNED` is what the reproduction's tuning chose, in ``results/paper/tuning``
(bootdqn's and su's in ``results/paper/<agent>-tuning``; base seed 0, 3 seeds, 300
episodes, 4 configurations per agent and env, the best mean ``final_return``); a test
checks the table against those folders. Envs without a tuning (DeepSea, the probes)
keep the presets.

This module is data: it knows no study, so the generic command can read it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

# results/paper/tuning/<env>-<agent> (bootdqn and su:
# results/paper/<agent>-tuning/<env>-<agent>): the chosen point of each folder.
TUNED: dict[str, dict[str, dict[str, float]]] = {
    "Acrobot-v1": {
        "ipblr": {"sigma": 0.3},
        "bdqn": {"sigma": 1.0, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 1.0},
        "su": {"noise_variance": 1.0, "policy_scale": 0.01},
    },
    "CartPole-v1": {
        "ipblr": {"sigma": 3.0},
        "bdqn": {"sigma": 0.1, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 3.0},
        "su": {"noise_variance": 1.0, "policy_scale": 0.01},
    },
    "MountainCar-v0": {
        "ipblr": {"sigma": 0.3},
        "bdqn": {"sigma": 0.3, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 3.0},
        "su": {"noise_variance": 1.0, "policy_scale": 1.0},
    },
}
TUNING_SOURCE = (
    "results/paper/tuning and, for bootdqn and su, results/paper/<agent>-tuning"
)

# Where no tuning applies. bdqn: the paper's beta = 100 and the small sigma it needs
# (with beta = 100 and sigma >= 1 its head refits plain least squares and Q grows);
# bootdqn: bsuite's boot_dqn learning rate (bsuite/baselines/jax/boot_dqn/agent.py).
AGENT_PRESETS: dict[str, dict[str, float]] = {
    "bdqn": {"sigma": 0.1, "beta": 100.0},
    "bootdqn": {"lr": 1e-3},
    # su: the authors' Adam rate, and their Atari code's 64 successor features (its
    # output layers are A x D wide and its bootstrap policy pays A D^2 a row: at the
    # shared D = 256 it runs at 0.2x dqn's env steps on CartPole, docs/performance.md).
    # A target copy on a period, as their Atari code has (update_interval), at the
    # classic-control DQN's 500 steps (purejaxrl's and CleanRL's): copied at every
    # episode's end instead, su's successor features and Q diverge on CartPole, whose
    # early episodes are 10 steps (its loss 1e4 by env step 3,000, 2e9 by 100,000).
    "su": {"lr": 1e-3, "feature_dim": 64, "target_period": 500},
}
# bsuite's boot_dqn on its own env: MLP [50, 50] (ReLU) members and priors, batch
# 128, replay 10,000 from 128 transitions on, a target copy every 4 steps (one SGD
# step per env step). K = 20 and prior_scale = 5 are the field defaults. The priors'
# values are computed on each minibatch there (prior_cache off): the committed DeepSea
# control ran so, and the library's default (on) would change its numerics by float
# rounding.
ENV_PRESETS: dict[tuple[str, str], dict[str, Any]] = {
    ("DeepSea-bsuite", "bootdqn"): {
        "hidden": 50,
        "feature_dim": 50,
        "activation": "relu",
        "batch_size": 128,
        "buffer_size": 10_000,
        "warmup": 128,
        "target_period": 4,
        "prior_cache": False,
    },
    # su: the authors' DeepSea spec (successor_uncertainties_tabular,
    # specs/deepsea_su.json and config.py's defaults): 20 features, phi's hidden layer
    # as wide (ReLU), batch 100, replay 10,000; learning from the first full batch.
    ("DeepSea-bsuite", "su"): {
        "hidden": 20,
        "feature_dim": 20,
        "activation": "relu",
        "batch_size": 100,
        "buffer_size": 10_000,
        "warmup": 100,
        # the copy at every episode's end, N steps apart, as every agent here but
        # bootdqn (the tabular code takes its targets from the online networks)
        "target_period": None,
    },
}
PRESET_SOURCES = {
    "bdqn": "the paper's beta = 100, with the small sigma it needs",
    "bootdqn": "bsuite's boot_dqn",
    "su": (
        "the authors' code (Adam 1e-3, 64 features, a target copy every 500 steps; "
        "on DeepSea their spec's sizes)"
    ),
}


def agent_defaults(env_id: str, agent: str) -> dict[str, Any]:
    """The preset values of ``agent`` on ``env_id``: its tuned ones over its presets."""
    return {
        **AGENT_PRESETS.get(agent, {}),
        **ENV_PRESETS.get((env_id, agent), {}),
        **TUNED.get(env_id, {}).get(agent, {}),
    }


def split(values: Mapping[str, Any], static_names) -> tuple[dict, dict]:
    """``values`` as (static fields, everything else)."""
    static = {k: v for k, v in values.items() if k in static_names}
    others = {k: v for k, v in values.items() if k not in static_names}
    return static, others
