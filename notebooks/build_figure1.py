"""Builds and executes ``notebooks/figure1_informative_prior.ipynb`` (paper Figure 1).

Run from the repository root: ``python notebooks/build_figure1.py``. The cells are
written here with nbformat, then executed with nbclient so that the stored notebook
holds its outputs (figures, table, and the ``FIGURE1_METRICS`` line the tests read).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).with_name("figure1_informative_prior.ipynb")
KERNEL = "python3"
TIMEOUT_S = 120

INTRO = """\
# Figure 1: what an informative prior keeps, and what it does not

The paper's toy regression (Section 4, Figure 1): fit $f(x) = \\sqrt{x}\\,\\sin(1.5x)$
from noisy samples with Bayesian linear regression on Gaussian RBF features, first on
$x \\in [0, 6]$, then on $x \\in [4, 10]$. The second fit uses one of three priors:

| panel | prior for the second fit | what it is |
|---|---|---|
| (b) | $N(0, \\sigma^2 I)$ | non-informative (BDQN) |
| (c) | $N(m_{prev}, \\sigma^2 I)$ | IP-BLR: previous posterior mean, isotropic |
| (d) | $N(m_{prev}, S_{prev})$ | full previous posterior: exact sequential Bayes |

The public API of `ipblr_jax` takes its prior as one object, and today the one kind
is isotropic: `IsotropicPrior(mean, scale)`, the prior $N(m_p, \\sigma^2 I)$.
Panel (d) is therefore computed as one fit on the union of both data sets with the
non-informative prior. That is the same posterior, exactly: the likelihood of the
two sets factorises,
$p(w \\mid D_1, D_2) \\propto p(D_2 \\mid w)\\, p(D_1 \\mid w)\\, p(w)$, and
$p(D_1 \\mid w)\\, p(w) \\propto N(w; m_{prev}, S_{prev})$. A cell below checks it
against the explicit update with the prior $N(m_{prev}, S_{prev})$, in NumPy.

The noise precision is held at the true value, $\\beta = 1 / 0.1^2 = 100$ (also the
paper's BDQN value), for every fit, so that the three posteriors differ only by
their prior."""

SETUP = """\
import json

import matplotlib.pyplot as plt
import numpy as np

from ipblr_jax import IsotropicPrior, beta_fixed_point, blr_update, posterior_covariance

NOISE_STD = 0.1
BETA = 1 / NOISE_STD**2  # the true noise precision, 100
SIGMA = 1.0  # prior standard deviation of each weight
CENTRES = np.linspace(0, 10, 30)
WIDTH = 0.5


def truth(x):
    return np.sqrt(x) * np.sin(1.5 * x)


def features(x):
    \"\"\"Gaussian RBF features [len(x), 30].\"\"\"
    return np.exp(-0.5 * ((np.asarray(x)[:, None] - CENTRES) / WIDTH) ** 2)


rng = np.random.default_rng(0)
x_first = np.sort(rng.uniform(0, 6, 60))
y_first = truth(x_first) + NOISE_STD * rng.normal(size=60)
x_second = np.sort(rng.uniform(4, 10, 60))
y_second = truth(x_second) + NOISE_STD * rng.normal(size=60)
x_test = np.linspace(0, 10, 501)"""

BETA_CHECK = """\
# beta_fixed_point (Algorithm 2) recovers the noise precision from the first data set;
# the fits below use the true value so that only their priors differ.
beta_hat, _, _ = beta_fixed_point(
    features(x_first), y_first, IsotropicPrior(np.zeros(30), SIGMA), 1.0, num_iters=200
)
print(f"beta from Algorithm 2 on [0, 6]: {float(beta_hat):.1f} (true {BETA:.0f})")"""

FITS = """\
flat = IsotropicPrior(np.zeros(len(CENTRES)), SIGMA)  # N(0, sigma^2 I)
first = blr_update(features(x_first), y_first, flat, BETA)  # panel (a)
informative = IsotropicPrior(first.mean, SIGMA)  # N(m_prev, sigma^2 I)
posteriors = {
    "non-informative": blr_update(features(x_second), y_second, flat, BETA),
    "IP-BLR": blr_update(features(x_second), y_second, informative, BETA),
    # N(m_prev, S_prev) as the prior == one fit on both sets from N(0, sigma^2 I).
    "full posterior": blr_update(
        features(np.r_[x_first, x_second]), np.r_[y_first, y_second], flat, BETA
    ),
}"""

FULL_CHECK = """\
# The full-posterior prior, explicitly, in float64 NumPy: the first posterior's
# precision P = I / sigma^2 + beta G_1, then S = (P + beta G_2)^-1 and
# m = S (P m_prev + beta Phi_2^T y_2), with m_prev = P^-1 beta Phi_1^T y_1.
phi1, phi2 = features(x_first), features(x_second)
prev_precision = np.eye(30) / SIGMA**2 + BETA * phi1.T @ phi1
prev_mean = np.linalg.solve(prev_precision, BETA * phi1.T @ y_first)
precision = prev_precision + BETA * phi2.T @ phi2
mean = np.linalg.solve(precision, prev_precision @ prev_mean + BETA * phi2.T @ y_second)
union = posteriors["full posterior"]
gap = np.max(np.abs(features(x_test) @ (mean - np.asarray(union.mean))))
print(f"explicit N(m_prev, S_prev) update vs the union fit: max |mean gap| {gap:.1e}")
assert gap < 1e-3"""

PLOT = """\
def predictive(post, x):
    \"\"\"Predictive mean and std, sqrt(1/beta + phi^T S' phi), at the inputs x.\"\"\"
    phi = features(x)
    mean = phi @ np.asarray(post.mean)
    cov = np.asarray(posterior_covariance(post))  # S', formed on demand
    var = 1 / BETA + np.einsum("nd,de,ne->n", phi, cov, phi)
    return mean, np.sqrt(var)


titles = [
    "(a) non-informative prior N(0, sigma^2 I), data on [0, 6]",
    "(b) non-informative prior N(0, sigma^2 I), data on [4, 10]",
    "(c) IP-BLR prior N(m_prev, sigma^2 I), data on [4, 10]",
    "(d) full-posterior prior N(m_prev, S_prev), data on [4, 10]",
]
fits = [first, *posteriors.values()]
data = [(x_first, y_first)] + 3 * [(x_second, y_second)]
fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True, sharey=True)
for ax, title, post, (x, y) in zip(axes.flat, titles, fits, data, strict=True):
    mean, std = predictive(post, x_test)
    band = (mean - 2 * std, mean + 2 * std)
    ax.fill_between(x_test, *band, alpha=0.25, label="mean +- 2 std")
    ax.plot(x_test, truth(x_test), "k--", lw=1, label="truth")
    ax.plot(x_test, mean, lw=2, label="posterior mean")
    ax.plot(x, y, ".", color="C3", ms=4, label="training data")
    ax.set_title(title, fontsize=10)
    ax.set_ylim(-4.5, 4.5)
axes[0, 0].legend(loc="lower left", fontsize=8)
for ax in axes[1]:
    ax.set_xlabel("x")
fig.tight_layout()
plt.show()"""

TABLE = """\
ranges = {"[0, 4]": (x_test >= 0) & (x_test <= 4), "[4, 10]": (x_test >= 4)}
metrics = {}
rows = [("(a) first fit, [0, 6]", first)] + [
    (name, post) for name, post in posteriors.items()
]
header = ("prior", "RMSE [0,4]", "RMSE [4,10]", "std [0,4]", "std [4,10]")
print("{:<24}{:>12}{:>13}{:>11}{:>12}".format(*header))
for name, post in rows:
    mean, std = predictive(post, x_test)
    error = mean - truth(x_test)
    metrics[name] = {
        f"{key} {part}": float(value)
        for part, inside in ranges.items()
        for key, value in (
            ("rmse", np.sqrt(np.mean(error[inside] ** 2))),
            ("std", np.mean(std[inside])),
        )
    }
    m = metrics[name]
    columns = (m["rmse [0, 4]"], m["rmse [4, 10]"], m["std [0, 4]"], m["std [4, 10]"])
    print("{:<24}{:>12.3f}{:>13.3f}{:>11.3f}{:>12.3f}".format(name, *columns))
print("FIGURE1_METRICS " + json.dumps(metrics))"""

CONCLUSION = """\
## What the IP-BLR prior keeps, and what it does not

- **It keeps the mean.** On $[0, 4]$, which the second data set never sees, the
  IP-BLR posterior mean (c) still follows the truth: its RMSE there is several times
  below that of the non-informative fit (b), which falls back to the prior mean 0 and
  misses by the size of the function itself. It is not quite as good as (d): the data
  on $[4, 6]$ pull the weights of the RBFs near $x = 4$, with nothing to hold them.
- **It does not keep the uncertainty.**
  $S' = (I / \\sigma^2 + \\beta \\Phi^T \\Phi)^{-1}$ does not depend on the prior
  mean $m_p$, so the IP-BLR predictive std on $[0, 4]$ is *exactly* the
  non-informative one: as wide as if nothing had been learned there. Only the
  full-posterior prior (d), exact sequential Bayes, is confident on $[0, 4]$ again,
  because it carries $S_{prev}$ forward.
- The paper's panel (c) looks like (d). With the prior $N(m_{prev}, \\sigma^2 I)$ of
  the paper's Definition 1, the band on $[0, 4]$ is the wide one of (b), around the
  good mean of (d). In the agent, Thompson sampling therefore keeps exploring in states
  the current BLR batch does not cover, around the values it remembers."""


def build() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell(INTRO),
        nbformat.v4.new_code_cell(SETUP),
        nbformat.v4.new_code_cell(BETA_CHECK),
        nbformat.v4.new_code_cell(FITS),
        nbformat.v4.new_code_cell(FULL_CHECK),
        nbformat.v4.new_code_cell(PLOT),
        nbformat.v4.new_code_cell(TABLE),
        nbformat.v4.new_markdown_cell(CONCLUSION),
    ]
    nb.metadata["kernelspec"] = {
        "name": KERNEL,
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def execute(nb: nbformat.NotebookNode, cwd: Path) -> nbformat.NotebookNode:
    client = NotebookClient(
        nb,
        timeout=TIMEOUT_S,
        kernel_name=KERNEL,
        resources={"metadata": {"path": str(cwd)}},
    )
    client.execute()
    return nb


def main() -> None:
    nb = execute(build(), NOTEBOOK.parent)
    nbformat.write(nb, NOTEBOOK)
    print(f"wrote {NOTEBOOK}")


if __name__ == "__main__":
    main()
