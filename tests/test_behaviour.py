"""Behaviour tests that can fail: each checks the library against a float64 NumPy
reference or a table worked by hand, never against the library itself.

* the TD loss (Algorithm 1 line 12) of dqn, ipblr and bootdqn: hand tables with known
  Q-values, and a float64 reference on real networks; the target carries no gradient;
* the BLR refit's prior mean: ``prior=informative`` is the last posterior mean,
  ``prior=zero`` is 0 (``tests/reference.py``, the textbook posterior);
* ``beta_rule=fixed`` keeps ``hp.beta`` through every refit, ``paper`` moves it;
* bdqn and noisynet learn the closed-form Q of the probe envs.

Every agent, config and state is built by the few helpers in the first section, so
that a change of the construction API touches only those.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from flax import linen as nn
from test_train import BLR_AGENTS, PROBE_OWN, tiny
from test_train import PROBE as TRAIN_PROBE

from ipblr_jax import agents, posterior_covariance
from ipblr_jax.agents.blr_head import BLRState
from ipblr_jax.agents.bootdqn import EnsembleBatch, EnsembleState
from ipblr_jax.config import HParams, StaticConfig, default_hparams
from ipblr_jax.harness.runner import Run, RunSpec

# ----------------------------------------------------------------------------- helpers

# Smaller than tests/test_train.py's tiny config: most tests here train nothing.
SMALLER = dict(hidden=8, feature_dim=4, buffer_size=64, batch_size=8, warmup=32)
SMALLER_BLR = dict(blr_size=32, blr_every=32)  # the BLR head's own options


def static_config(agent: str, env_id: str = "CartPole-v1", **changes) -> StaticConfig:
    """A tiny compiled-in config for ``agent`` (CartPole unless ``env_id`` is given):
    test_train's ``tiny``, smaller still."""
    own = SMALLER_BLR if agent in BLR_AGENTS else {}
    values = {"eval_episodes": 1, "max_steps_in_episode": 10, **SMALLER, **own}
    return tiny(env_id, agent, **{**values, **changes})


def hparams(agent: str = "ipblr", **changes) -> HParams:
    """Traced hyperparameters, as the agents see them inside the program."""
    return default_hparams(agent, **changes).as_arrays()


def build_agent(static: StaticConfig, num_actions: int = 2) -> agents.Agent:
    """The agent of ``static``, with its own networks."""
    return agents.make_agent(static, num_actions)


def stub_agent(static: StaticConfig, module: nn.Module, num_actions: int = 2):
    """The agent of ``static`` with its network replaced by ``module`` (a known Q)."""
    return dataclasses.replace(build_agent(static, num_actions), module=module)


def agent_state(agent, params, target_params, *, mean=None, prior=None):
    """An agent state with the given online and target params; ``mean [A, D]``: the
    BLR head's posterior mean (its prior ``N(0, I)`` otherwise); ``prior``: bootdqn's
    frozen prior params."""
    if agent.static.agent == "bootdqn":
        return EnsembleState(params, target_params, prior)
    if agent.static.agent not in BLR_AGENTS:
        return agents.QState(params, target_params)
    posterior = agent.initial_posterior(1.0)
    if mean is not None:
        posterior = posterior._replace(mean=jnp.asarray(mean, jnp.float32))
    return BLRState(params, target_params, posterior, beta=jnp.float32(1.0))


def fresh_state(agent, hp: HParams, obs_dim: int, seed: int = 0):
    """A freshly initialised agent state (its params from ``seed``)."""
    return jax.jit(lambda key: agent.init(key, obs_dim, hp))(jax.random.key(seed))


def transitions(obs, action, reward, next_obs, terminated, **extra) -> agents.Batch:
    """A batch of transitions; ``extra``: bootdqn's ``mask``, ``prior_q``, ... (its
    own rows, :class:`EnsembleBatch`)."""
    rows = EnsembleBatch if extra else agents.Batch
    return rows(
        obs=jnp.asarray(obs, jnp.float32),
        action=jnp.asarray(action, jnp.int32),
        reward=jnp.asarray(reward, jnp.float32),
        next_obs=jnp.asarray(next_obs, jnp.float32),
        terminated=jnp.asarray(terminated, bool),
        **{k: jnp.asarray(v) for k, v in extra.items()},
    )


def train(static: StaticConfig, hp: HParams, steps: int, seeds: int = 2) -> Run:
    """A run of exactly ``steps`` env steps per seed (no episode budget)."""
    spec = RunSpec(
        static, (hp,), seeds=seeds, steps=steps, eval_every=10**9, episodes=0
    )
    run = Run(spec)
    run.run()
    return run


def point_agent(run: Run, point: int):
    """Point ``point``'s trained agent state and its env step count."""
    state = jax.tree.map(lambda x: x[point], run.state)
    return state.agent, int(state.step)


def kernel(array) -> dict:
    """The params of ``nn.Dense(use_bias=False)`` with this kernel."""
    return {"params": {"kernel": jnp.asarray(array, jnp.float32)}}


KEY = jax.random.key(0)  # the TD loss's key (read by noisynet only)


def td_loss_and_grads(agent, state, hp, batch):
    """The loss, its gradient in the online params and in the target params."""

    @jax.jit
    def value_and_grads(state, hp, batch):
        def loss(params, target_params):
            state_at = state._replace(target_params=target_params)
            return agent.td_loss(params, state_at, hp, batch, KEY)

        return jax.value_and_grad(loss, (0, 1))(state.params, state.target_params)

    value, (online, target) = value_and_grads(state, hp, batch)
    return float(value), online, target


# ----------------------------------------------------------------------------- TD loss
#
# The hand table: three states s0, s1, s2 (one-hot observations), two actions,
# gamma = 0.5. The Q-values are known exactly (the networks are linear in the one-hot
# observation), so every target and every squared error is worked out here:
#
#   Q  = [[1, 2], [0, -1], [3, 0.5]]       Q^- = [[0.5, 1.5], [-2, -1], [4, 1]]
#
#   row  s   a  r   s'  term  Q(s,a)  y = r + 0.5 (1 - term) max_a Q^-(s',a)  y - Q
#   0    s0  1  1   s1  no    2       1 + 0.5 * -1 = 0.5                       -1.5
#   1    s1  0  2   s2  yes   0       2 (terminal: 4 if it bootstrapped)        2
#   2    s2  0  -1  s0  no    3       -1 + 0.5 * 1.5 = -0.25                   -3.25
#
#   loss = (2.25 + 4 + 10.5625) / 3 = 16.8125 / 3
#   dloss/dQ(s,a) = -2 (y - Q) / 3: (s0,1) 1, (s1,0) -4/3, (s2,0) 13/6, else 0.

GAMMA = 0.5
EYE3 = np.eye(3, dtype=np.float32)
OBS, ACTION, REWARD = EYE3[[0, 1, 2]], [1, 0, 0], [1.0, 2.0, -1.0]
NEXT_OBS, TERMINATED = EYE3[[1, 2, 0]], [False, True, False]
Q_ONLINE = [[1.0, 2.0], [0.0, -1.0], [3.0, 0.5]]
Q_TARGET = [[0.5, 1.5], [-2.0, -1.0], [4.0, 1.0]]
HAND_LOSS = 16.8125 / 3
HAND_GRAD_Q = [[0.0, 1.0], [-4 / 3, 0.0], [13 / 6, 0.0]]

# ipblr: Q = phi(s) @ m^T with phi(s) = s @ W (D = 2). With the non-symmetric head
# m = [[1, 1], [0, 2]] (Q(s,0) = phi_0 + phi_1, Q(s,1) = 2 phi_1), these W give the
# same Q and Q^- as above; the loss's gradient in W is dloss/dQ @ m.
BLR_MEAN = [[1.0, 1.0], [0.0, 2.0]]
PHI_ONLINE = [[0.0, 1.0], [0.5, -0.5], [2.75, 0.25]]
PHI_TARGET = [[-0.25, 0.75], [-1.5, -0.5], [3.5, 0.5]]
HAND_GRAD_PHI = [[0.0, 2.0], [-4 / 3, -4 / 3], [13 / 6, 13 / 6]]

# bootdqn, K = 2, Q_k = f_k + p_k. Member 0: p_0 = 0, f_0 = Q, f_0^- = Q^- (the table
# above). Member 1: p_1 = 1 everywhere, f_1 = -1 and f_1^- = 1, so Q_1 = 0 and
# Q_1^- = 2: y = 1 + 0.5 * 2 = 2, 2 (terminal), -1 + 0.5 * 2 = 0, and y - Q_1 = 2, 2, 0.
# (Without its prior, Q_1 = -1 and Q_1^- = 1: other errors.)
#   no mask:   loss = 16.8125 / 3 + 8 / 3; member 1's dloss/dQ = -4/3 at (s0,1), (s1,0)
#   mask [[1, 1], [0, 1], [1, 0]] (member 0 learns rows 0 and 2, member 1 rows 0, 1):
#              loss = (2.25 + 10.5625) / 2 + (4 + 4) / 2 = 6.40625 + 4
#              dloss/dQ_0 = -(y - Q_0): (s0,1) 1.5, (s2,0) 3.25; dloss/dQ_1: -2, -2.
ONES = np.ones((3, 2), np.float32)
ZEROS = np.zeros((3, 2), np.float32)
MEMBER_ONLINE = np.stack([Q_ONLINE, -ONES])
MEMBER_TARGET = np.stack([Q_TARGET, ONES])
MEMBER_PRIOR = np.stack([ZEROS, ONES])
MASK = np.array([[1, 1], [0, 1], [1, 0]], bool)
HAND_ENSEMBLE = {
    "bootdqn": (
        16.8125 / 3 + 8 / 3,
        [HAND_GRAD_Q, [[0.0, -4 / 3], [-4 / 3, 0.0], [0.0, 0.0]]],
    ),
    "bootdqn-masked": (
        6.40625 + 4.0,
        [[[0.0, 1.5], [0.0, 0.0], [3.25, 0.0]], [[0.0, -2.0], [-2.0, 0.0], ZEROS[0]]],
    ),
}


def hand_case(case: str):
    """``(agent, state, batch, loss, grad)`` of the hand table for ``case``."""
    batch = transitions(OBS, ACTION, REWARD, NEXT_OBS, TERMINATED)
    if case == "dqn":
        agent = stub_agent(static_config("dqn"), nn.Dense(2, use_bias=False))
        state = agent_state(agent, kernel(Q_ONLINE), kernel(Q_TARGET))
        return agent, state, batch, HAND_LOSS, HAND_GRAD_Q
    if case == "ipblr":
        static = static_config("ipblr", feature_dim=2)
        agent = stub_agent(static, nn.Dense(2, use_bias=False))
        params, target = kernel(PHI_ONLINE), kernel(PHI_TARGET)
        state = agent_state(agent, params, target, mean=BLR_MEAN)
        return agent, state, batch, HAND_LOSS, HAND_GRAD_PHI
    static = static_config("bootdqn", ensemble_size=2)
    agent = stub_agent(static, nn.Dense(2, use_bias=False))
    params, target = kernel(MEMBER_ONLINE), kernel(MEMBER_TARGET)
    loss, grad = HAND_ENSEMBLE["bootdqn-masked" if "masked" in case else "bootdqn"]
    batch = EnsembleBatch(*batch)  # bootdqn's rows: the transition and its own
    if "masked" in case:
        batch = batch._replace(mask=jnp.asarray(MASK))
    prior = kernel(MEMBER_PRIOR)
    if "cached" in case:  # the priors' values stored with the rows, [N, K, A]
        batch = batch._replace(
            prior_q=jnp.asarray(MEMBER_PRIOR.transpose(1, 0, 2)[[0, 1, 2]]),
            next_prior_q=jnp.asarray(MEMBER_PRIOR.transpose(1, 0, 2)[[1, 2, 0]]),
        )
        prior = kernel(100 + MEMBER_PRIOR)  # not read: the batch carries the values
    state = agent_state(agent, params, target, prior=prior)
    return agent, state, batch, loss, grad


@pytest.mark.parametrize(
    "case", ["dqn", "ipblr", "bootdqn", "bootdqn-masked", "bootdqn-cached"]
)
def test_td_loss_hand_table(case):
    """The TD loss and its gradient on the hand table above (worked by hand; rtol
    1e-6, float32). The target network's params get exactly zero gradient: the
    target is a constant (stop_gradient), whatever theta^- is."""
    agent, state, batch, loss, grad = hand_case(case)
    hp = hparams(agent.static.agent, gamma=GAMMA)
    value, online, target = td_loss_and_grads(agent, state, hp, batch)
    assert value == pytest.approx(loss, rel=1e-6)
    np.testing.assert_allclose(
        online["params"]["kernel"], np.asarray(grad), rtol=1e-6, atol=1e-6
    )
    for leaf in jax.tree.leaves(target):
        np.testing.assert_array_equal(leaf, np.zeros_like(leaf))


def td_reference(q, next_q, batch: agents.Batch, gamma: float, rows=None):
    """float64 NumPy: the mean squared TD error of ``q [N, A]`` against
    ``r + gamma (1 - term) max_a next_q``, over ``rows [N]`` (weights in {0, 1}; all
    rows if None), and its gradient in ``q`` (the online values only)."""
    q, next_q = np.asarray(q, np.float64), np.asarray(next_q, np.float64)
    reward = np.asarray(batch.reward, np.float64)
    continues = 1.0 - np.asarray(batch.terminated, np.float64)
    target = reward + gamma * continues * next_q.max(-1)
    index = np.arange(q.shape[0]), np.asarray(batch.action)
    error = target - q[index]
    rows = np.ones_like(error) if rows is None else np.asarray(rows, np.float64)
    count = max(rows.sum(), 1.0)
    grad_q = np.zeros_like(q)
    grad_q[index] = -2.0 * rows * error / count
    return np.sum(rows * error**2) / count, grad_q


def random_batch(rng, rows: int, obs_dim: int, num_actions: int, members: int = 0):
    """Random transitions, a third of them terminal; bootdqn's mask if ``members``."""
    extra = {"mask": rng.random((rows, members)) < 0.6} if members else {}
    return transitions(
        rng.normal(size=(rows, obs_dim)),
        rng.integers(0, num_actions, rows),
        rng.normal(size=rows),
        rng.normal(size=(rows, obs_dim)),
        rng.random(rows) < 0.35,
        **extra,
    )


def perturbed(params, rng, scale=0.3):
    """``params`` plus Gaussian noise: a target network apart from the online one."""
    return jax.tree.map(
        lambda x: jnp.asarray(
            np.asarray(x) + scale * rng.normal(size=x.shape), x.dtype
        ),
        params,
    )


def q_function(agent, state, rng):
    """``(state, q_of)``: ``q_of(params, obs)``, the network's Q-values ``[K, N, A]``
    (K = 1 but for bootdqn's members, each with its frozen prior net added); for
    ipblr, the state's posterior mean is set to a random one, which ``q_of`` uses."""
    if agent.static.agent == "ipblr":
        mean = jnp.asarray(rng.normal(size=state.posterior.mean.shape), jnp.float32)
        state = state._replace(posterior=state.posterior._replace(mean=mean))

        def q_of(params, obs):  # [1, N, A]
            return (agent.module.apply(params, obs) @ mean.T)[None]

    elif agent.static.agent == "bootdqn":
        apply = jax.vmap(agent.module.apply, in_axes=(0, None))

        def q_of(params, obs):  # [K, N, A]
            return apply(params, obs) + apply(state.prior_params, obs)

    else:

        def q_of(params, obs):
            return agent.module.apply(params, obs)[None]

    return state, q_of


def library_td_loss(agent, state, hp, batch, q_of):
    """The library's loss, its gradients in ``(theta, theta^-)``, its gradient with
    theta^- = theta tied into one argument, and the Q-values ``(q, next_q,
    next_q_online)`` of ``q_of`` at the online, target and online params."""

    @jax.jit
    def library(state, batch):
        def loss(params, target_params):
            state_at = state._replace(target_params=target_params)
            return agent.td_loss(params, state_at, hp, batch, KEY)

        def tied(params):  # theta^- = theta, one argument
            return loss(params, params)

        value, grads = jax.value_and_grad(loss, (0, 1))(
            state.params, state.target_params
        )
        values = (
            q_of(state.params, batch.obs),
            q_of(state.target_params, batch.next_obs),
            q_of(state.params, batch.next_obs),
        )
        return value, grads, jax.grad(tied)(state.params), values

    return library(state, batch)


def reference_td_loss(q, next_q, batch: agents.Batch, gamma: float):
    """float64 NumPy: the sum over members of :func:`td_reference` on each member's
    rows, and the gradients ``[K, N, A]`` in ``q``."""
    losses, grads = zip(
        *(
            td_reference(q[k], next_q[k], batch, gamma, rows)
            for k, rows in enumerate(member_rows(batch, q.shape[0]))
        ),
        strict=True,
    )
    return sum(losses), np.stack(grads)


def pullback(q_of, params, obs, cotangents):
    """The params' gradients at each of ``cotangents [2, K, N, A]``, pulled back
    through ``q_of(params, obs)``."""

    @jax.jit
    def pull(cotangents):
        _, vjp = jax.vjp(lambda p: q_of(p, obs), params)
        return [vjp(c)[0] for c in cotangents]

    return pull(cotangents)


@pytest.mark.parametrize("case", ["dqn", "ipblr", "bootdqn", "bootdqn-masked"])
def test_td_loss_matches_float64_reference(case, rng):
    """Real networks at random params: the loss equals the float64 NumPy TD loss
    (:func:`td_reference`; the targets, max, terminal masking and mean in NumPy, the
    network outputs from ``module.apply``), rtol 1e-5; bootdqn: the sum over members of
    each member's loss over its masked rows. The gradient in the online params equals
    the pullback of NumPy's gradient in the online Q-values alone (rtol 1e-4), also
    with theta^- = theta tied into one argument (the target takes no gradient then
    either)."""
    gamma, num_actions, obs_dim = 0.9, 3, 4
    agent_name = case.split("-")[0]
    own = dict(ensemble_size=3) if agent_name == "bootdqn" else {}
    static = static_config(agent_name, **own)
    agent = build_agent(static, num_actions)
    hp = hparams(agent_name, gamma=gamma)
    state = fresh_state(agent, hp, obs_dim)
    state = state._replace(target_params=perturbed(state.params, rng))
    members = static.options.ensemble_size if case == "bootdqn-masked" else 0
    batch = random_batch(rng, 24, obs_dim, num_actions, members)
    state, q_of = q_function(agent, state, rng)

    value, (online, target), tied, (q, next_q, next_q_online) = library_td_loss(
        agent, state, hp, batch, q_of
    )
    expected, grad_q = reference_td_loss(q, next_q, batch, gamma)
    grad_q_tied = reference_td_loss(q, next_q_online, batch, gamma)[1]
    expected_grad, expected_tied = pullback(
        q_of, state.params, batch.obs, jnp.asarray([grad_q, grad_q_tied])
    )
    assert float(value) == pytest.approx(expected, rel=1e-5)
    assert_trees_close(online, expected_grad)
    for leaf in jax.tree.leaves(target):
        np.testing.assert_array_equal(leaf, np.zeros_like(leaf))
    # theta^- = theta, one argument: the gradient is still the online part only.
    assert_trees_close(tied, expected_tied)


def member_rows(batch: agents.Batch, members: int):
    """Each member's rows of ``batch``: its mask column, or None (all rows)."""
    if getattr(batch, "mask", None) is None:  # a Batch, or rows without a mask
        return [None] * members
    return [np.asarray(batch.mask[:, k]) for k in range(members)]


def assert_trees_close(actual, expected, rtol=1e-4, atol=1e-6):
    for a, b in zip(jax.tree.leaves(actual), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------- refit


def refit_problem(rng, num_actions=3, rows=40, obs_dim=4):
    """A head refit's inputs: a batch (action 2 rare, so its prior matters, some rows
    invalid), ``valid [M]`` and the previous posterior mean ``m_prev [A, D]``."""
    batch = random_batch(rng, rows, obs_dim, num_actions)
    action = rng.choice(num_actions, rows, p=[0.5, 0.45, 0.05])
    batch = batch._replace(action=jnp.asarray(action, jnp.int32))
    valid = rng.random(rows) > 0.15
    m_prev = 2.0 * rng.normal(size=(num_actions, SMALLER["feature_dim"]))
    return batch, valid, m_prev


def refit_regression(agent, state, hp, batch, valid):
    """float64 NumPy: a refit's per-action regression ``(phi [A, M, D], y [A, M],
    mask [A, M])``: the features ``phi(s)`` of the online torso, the targets
    ``y = r + gamma (1 - term) max_a m_a^T phi^-(s')`` with the current head ``m`` and
    the target torso, and each action's valid rows that took it."""
    features = jax.jit(
        lambda s, b: (
            agent.module.apply(s.params, b.obs),
            agent.module.apply(s.target_params, b.next_obs),
        )
    )
    phi, phi_next = (np.asarray(x, np.float64) for x in features(state, batch))
    m = np.asarray(state.posterior.mean, np.float64)
    continues = 1.0 - np.asarray(batch.terminated, np.float64)
    bootstrap = np.max(phi_next @ m.T, -1)
    y = np.asarray(batch.reward, np.float64) + float(hp.gamma) * continues * bootstrap
    num_actions = m.shape[0]
    action = np.asarray(batch.action)
    mask = (action[None] == np.arange(num_actions)[:, None]) & valid[None]
    phi_a = np.broadcast_to(phi, (num_actions,) + phi.shape)
    return phi_a, np.broadcast_to(y, mask.shape), mask


@pytest.fixture(scope="module")
def refits():
    """``prior -> (agent, jitted head_update)`` for ipblr with ``beta_rule=fixed``."""
    out = {}
    for prior in ("informative", "zero"):
        agent = build_agent(static_config("ipblr", prior=prior, beta_rule="fixed"), 3)
        out[prior] = agent, jax.jit(agent.head_update)
    return out


@pytest.mark.parametrize("prior", ["informative", "zero"])
def test_refit_prior_mean_is_the_last_posterior_mean_or_zero(prior, refits, rng):
    """One head refit with a known previous mean m_prev against the float64 posterior
    of tests/reference.py, (beta Phi^T Phi + I / sigma^2)^-1 (beta Phi^T y + m_p /
    sigma^2) per action on its valid rows, with m_p = m_prev (informative) or 0
    (zero), and the targets from m_prev in both: the mean to rtol 1e-5 (atol 2e-5),
    the covariance to atol 2e-6 (seen: errors near 1e-6 and 1e-7). The two priors'
    reference means differ by far more than that, so the wrong prior mean fails."""
    agent, head_update = refits[prior]
    hp = hparams(gamma=0.9, sigma=0.5, beta=7.0)
    batch, valid, m_prev = refit_problem(rng)
    state = fresh_state(agent, hp, 4)
    state = state._replace(
        target_params=perturbed(state.params, rng),
        posterior=state.posterior._replace(mean=jnp.asarray(m_prev, jnp.float32)),
    )
    new, metrics = head_update(state, hp, batch, jnp.asarray(valid))
    assert int(metrics.failed) == 0
    phi, y, mask = refit_regression(agent, state, hp, batch, valid)
    means = {
        name: reference.blr_update(phi, y, mean, float(hp.options.sigma), 7.0, mask)
        for name, mean in (("informative", m_prev), ("zero", np.zeros_like(m_prev)))
    }
    expected = means[prior]
    np.testing.assert_allclose(new.posterior.mean, expected.mean, rtol=1e-5, atol=2e-5)
    covariance = posterior_covariance(new.posterior)
    np.testing.assert_allclose(covariance, expected.cov, atol=2e-6)
    other = means["zero" if prior == "informative" else "informative"]
    assert np.abs(other.mean - expected.mean).max() > 0.1


# ----------------------------------------------------------------------------- beta


@pytest.mark.parametrize("rule", ["fixed", "paper"])
def test_refits_keep_fixed_beta_and_paper_moves_it(rule, rng):
    """Three refits in a row from a state whose beta (3.0) is not hp.beta (7.0).
    fixed: every refit's HeadMetrics.beta and the state's beta are exactly 7.0 (bit
    for bit); paper: the refit warm-starts from the state's beta and iterates
    Algorithm 2, so the beta leaves both 3.0 and 7.0 and matches the float64
    reference's fixed point (tests/reference.py, num_iters=5, rtol 1e-5)."""
    static = static_config("bdqn", beta_rule=rule, num_iters=5)
    agent = build_agent(static, 3)
    head_update = jax.jit(agent.head_update)
    hp = hparams("bdqn", gamma=0.9, sigma=0.5, beta=7.0)
    state = fresh_state(agent, hp, 4)._replace(beta=jnp.float32(3.0))
    for _ in range(3):
        batch, valid, _ = refit_problem(rng)
        before = state
        state, metrics = head_update(state, hp, batch, jnp.asarray(valid))
        assert int(metrics.failed) == 0
        if rule == "fixed":
            assert float(metrics.beta) == 7.0 and float(state.beta) == 7.0
            continue
        assert float(metrics.beta) == float(state.beta)
        assert float(state.beta) not in (3.0, 7.0)
        phi, y, mask = refit_regression(agent, before, hp, batch, valid)
        beta_ref, _, _ = reference.beta_fixed_point(
            phi,
            y,
            np.zeros(phi.shape[::2]),  # bdqn: prior=zero
            0.5,
            float(before.beta),
            num_iters=5,
            rule="paper",
            mask=mask,
            with_evidence=False,
        )
        assert float(state.beta) == pytest.approx(beta_ref, rel=1e-5)


# ----------------------------------------------------------------------------- probes

PROBE = {**TRAIN_PROBE, "eval_episodes": 1}  # test_train's probe sizes
PROBE_BLR = PROBE_OWN["ipblr"]  # bdqn too: 10 blocks of 200 steps
PROBE_STEPS = 2200  # every step trained: no episode budget (noisynet: 1 block)
PROBE_GAMMA = 0.9
PROBE_BETA = 7.0  # bdqn's fixed beta (beta_rule=fixed is bdqn's own)


@pytest.fixture(scope="module")
def probe_runs():
    """``(agent, env_id) -> Run``, each trained once for the module."""
    cache = {}

    def get(agent: str, env_id: str) -> Run:
        if (agent, env_id) not in cache:
            own = PROBE_BLR if agent in BLR_AGENTS else {}
            static = static_config(agent, env_id=env_id, **PROBE, **own)
            beta = dict(beta=PROBE_BETA) if agent in BLR_AGENTS else {}
            hp = default_hparams(agent, lr=3e-3, gamma=PROBE_GAMMA, **beta)
            cache[agent, env_id] = train(static, hp, PROBE_STEPS)
        return cache[agent, env_id]

    yield get
    cache.clear()


@pytest.mark.parametrize("agent", ["bdqn", "noisynet"])
@pytest.mark.parametrize("env_id", ["Probe-OneStep", "Probe-TwoStep"])
def test_probe_q_values(agent, env_id, probe_runs):
    """bdqn (posterior mean head) and noisynet (noise-free net) learn the closed-form
    Q of the probes (gamma 0.9): Q = 1 on Probe-OneStep, Q(s0) = 0.9 and Q(s1) = 1 on
    Probe-TwoStep, for both actions and both seeds, within atol 0.05 (a wrong gamma,
    e.g. 1, is off by 0.1 at s0). dqn and ipblr: tests/test_train.py. Every one of
    the 2200 env steps is trained (no episode budget cuts the run short)."""
    run = probe_runs(agent, env_id)
    assert run.steps_done == run.spec.total_steps == PROBE_STEPS
    made = build_agent(run.spec.static)
    length = 1 if env_id == "Probe-OneStep" else 2
    truth = PROBE_GAMMA ** (length - 1 - np.arange(length))  # Q(s_k, .), both actions
    for point in range(run.spec.num_points):
        state, steps = point_agent(run, point)
        assert steps == PROBE_STEPS
        q = made.greedy_q(state, jnp.eye(length))
        np.testing.assert_allclose(q, np.repeat(truth[:, None], 2, 1), atol=0.05)


def test_training_with_fixed_beta_keeps_it(probe_runs):
    """bdqn (beta_rule=fixed) over a whole run (the Probe-TwoStep one): every block's
    refit records HeadMetrics.beta == hp.beta == 7.0 exactly, for all ten blocks
    and both seeds, and each trained state's beta is 7.0."""
    run = probe_runs("bdqn", "Probe-TwoStep")
    assert run.spec.static.options.beta_rule == "fixed"
    beta = run.metrics()["beta"]
    blocks = (PROBE_STEPS - PROBE["warmup"]) // PROBE_BLR["blr_every"]
    assert beta.shape == (1, 2, blocks)
    np.testing.assert_array_equal(beta, np.full_like(beta, PROBE_BETA))
    for point in range(run.spec.num_points):
        assert float(point_agent(run, point)[0].beta) == PROBE_BETA
