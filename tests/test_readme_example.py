"""The README's example for outside agents, run verbatim."""

from __future__ import annotations

import numpy as np

EXAMPLE = """\
import jax
import jax.numpy as jnp
from ipblr_jax import beta_fixed_point, td_targets, thompson_sample

A, N, D = 2, 1000, 256  # actions, BLR training rows, feature dim
k_phi, k_next, k_act, k_draw = jax.random.split(jax.random.key(0), 4)
phi = jnp.tanh(jax.random.normal(k_phi, (N, D)))  # your network's phi(s_i)
next_q = jax.random.normal(k_next, (N, A))  # m_a^T phi_target(s'_i)
actions = jax.random.randint(k_act, (N,), 0, A)  # a_i
reward, terminated = jnp.ones(N), jnp.zeros(N, bool)  # terminated, not truncated
y = td_targets(reward, terminated, 0.99, next_q)  # [N], paper eq (4)
mask = actions == jnp.arange(A)[:, None]  # [A, N]: row i trains action a_i only
beta, posterior, history = beta_fixed_point(  # Algorithm 2, one shared beta
    jnp.broadcast_to(phi, (A, N, D)), jnp.broadcast_to(y, (A, N)),
    jnp.zeros((A, D)), sigma=1.0, beta=1.0, mask=mask, num_iters=20,
)  # IP-BLR: next time pass prior_mean=posterior.mean and beta=beta
w = thompson_sample(k_draw, posterior)  # [A, D], one draw per action
action = jnp.argmax(w @ phi[0])  # act greedily on the draw in state s_0
"""


def test_readme_example_is_in_the_readme():
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert EXAMPLE in readme, "README example and tests/test_readme_example.py differ"


def test_readme_example_runs_verbatim():
    namespace: dict = {}
    exec(compile(EXAMPLE, "README example", "exec"), namespace)
    num_actions, num_features = namespace["A"], namespace["D"]
    assert namespace["w"].shape == (num_actions, num_features)
    assert namespace["posterior"].mean.shape == (num_actions, num_features)
    assert namespace["history"].beta.shape == (21,)
    beta = float(namespace["beta"])
    assert np.isfinite(beta) and beta > 0
    assert 0 <= int(namespace["action"]) < num_actions
    assert len(EXAMPLE.splitlines()) <= 20
