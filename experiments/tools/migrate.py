"""The one-off script that rewrote the committed run folders to the split config
schema; kept as the record of how their ``config.json`` and ``summary.json`` were
rewritten, run once:

    python -m experiments.tools.migrate [ROOT ...]    # default: results

Before the split, a run's ``config.json`` held one flat ``static`` dict with every
agent's static fields, and a flat ``hparams`` dict per point with every agent's traced
ones. Now ``static`` is ``StaticConfig.to_dict()`` (the env, with its own options, the
agent's own options and the shared fields) and each point is ``HParams.flat()`` (``lr``,
``gamma`` and the agent's own). For every ``ROOT/**/config.json`` in the old form
this script

* fills each field that the saved config lacks as the old code did when it read the
  folder back: the old dataclass defaults (``targets`` mean, ``target_period`` null,
  ...), the old resolution of null fields (``draw`` step, bootdqn's episode; ipblr's
  and bdqn's prior and beta rule), DeepSea's ``mapping`` shared and bootdqn's
  ``prior_cache`` false where the field was missing (the old reader's fill-in: the
  behaviour of the runs saved before those fields), null on DeepSea seed, and on other
  envs ``prior_cache`` on; and the run's own missing fields at ``RunSpec``'s defaults
  (``first_seed`` 0, ``solve_return`` null, ``nonfinite`` stop);
* keeps only what applies to the run's agent and env (dqn's runs lose ``sigma``,
  ``beta``, ``ensemble_size``, ...; bootdqn's its ``draw``, which was always episode;
  a non-DeepSea run ``size`` and ``mapping``), after checking that each dropped field
  held the only value the old code allowed there or one it never read; a field that
  changed what ran (a dqn run's ``blr_every`` other than 2000, its block length then
  and never since) is refused, so no config is rewritten to one that did not run;
* checks that the result parses strictly (``RunPlan.from_config``) and writes it back,
  with each ``summary.json`` point's ``hparams`` cut to the same keys (and checked to
  be its run's point).

A folder already in the new form is left as it is; a folder that cannot be rewritten is
named, and nothing is written while any can't.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from experiments.command import folder
from experiments.command.plan import SPEC_KEYS, RunPlan
from experiments.command.records import read_json, write_json
from ipblr_jax import envs
from ipblr_jax.agents import FAMILIES
from ipblr_jax.agents.base import BLOCK_STEPS
from ipblr_jax.config import group_fields
from ipblr_jax.harness.runner import RunSpec

# The flat StaticConfig's fields and defaults before the split.
OLD_STATIC = {
    "env_id": "CartPole-v1",
    "max_steps_in_episode": None,
    "size": None,
    "agent": "ipblr",
    "prior": None,
    "beta_rule": None,
    "hidden": 50,
    "feature_dim": 256,
    "activation": "tanh",
    "buffer_size": 100_000,
    "batch_size": 64,
    "blr_size": 1000,
    "num_iters": 20,
    "blr_every": 2000,
    "warmup": 1000,
    "target_period": None,
    "eval_episodes": 10,
    "noisy_sigma_0": 0.5,
    "beta_min": 1e-6,
    "beta_max": 1e8,
    "draw": None,
    "ensemble_size": 20,
    "mask_prob": 1.0,
    "prior_cache": None,
    "mapping": None,
    "targets": "mean",
}
# The flat HParams' fields and defaults before the split.
OLD_HPARAMS = {
    "lr": 3e-4,
    "gamma": 0.99,
    "sigma": 1.0,
    "beta": 1.0,
    "eps_start": 1.0,
    "eps_end": 0.01,
    "eps_decay_steps": 5000.0,
    "prior_scale": 5.0,
    "beta_prior_nu": 0.0,
    "beta_prior_s0": 1.0,
}
OLD_HEAD = {"ipblr": ("informative", "paper"), "bdqn": ("zero", "fixed")}
SHARED = (
    "hidden",
    "feature_dim",
    "activation",
    "buffer_size",
    "batch_size",
    "warmup",
    "target_period",
    "eval_episodes",
)
# Fields an agent's old config may hold only at one value (the old code refused or
# forced the others): dropping them loses nothing.
FORCED = {
    "dqn": {"draw": "step", "targets": "mean", "prior_cache": None},
    "noisynet": {"targets": "mean", "prior_cache": None},
    "bootdqn": {"draw": "episode", "targets": "mean"},
    "ipblr": {"prior_cache": None},
    "bdqn": {"prior_cache": None},
}


class Refused(ValueError):
    """A config that cannot be rewritten without changing what it says ran."""


def resolved_static(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A flat saved static config as the old code read it back: its fill-ins for the
    folders saved before a field existed, the defaults, then the old
    ``StaticConfig.__post_init__``'s resolution of the nulls."""
    unknown = [name for name in saved if name not in OLD_STATIC]
    if unknown:
        raise Refused(f"static has a field the old schema did not: {unknown[0]!r}")
    env_id = envs.resolve_env_id(saved.get("env_id", OLD_STATIC["env_id"]))
    fields = dict(saved)
    if env_id in envs.MAPPED and "mapping" not in fields:
        fields["mapping"] = "shared"  # saved before mapping: gymnax's one mapping
    if fields.get("agent") == "bootdqn" and "prior_cache" not in fields:
        fields["prior_cache"] = False  # saved before prior_cache: priors per batch
    s = {**OLD_STATIC, **fields, "env_id": env_id}
    agent = s["agent"]
    if agent not in FAMILIES:
        raise Refused(f"unknown agent {agent!r}")
    if env_id in envs.SIZED and s["size"] is None:
        s["size"] = int(envs.make_env(env_id)[0].size)
    if s["max_steps_in_episode"] is None:
        raise Refused("max_steps_in_episode is null (every saved config resolved it)")
    if agent in OLD_HEAD:
        prior, rule = OLD_HEAD[agent]
        s["prior"] = s["prior"] or prior
        s["beta_rule"] = s["beta_rule"] or rule
    s["draw"] = s["draw"] or ("episode" if agent == "bootdqn" else "step")
    if agent == "bootdqn" and s["prior_cache"] is None:
        s["prior_cache"] = env_id not in envs.MAPPED
    if env_id in envs.MAPPED:
        s["mapping"] = s["mapping"] or "seed"
    return s


def new_static(saved: Mapping[str, Any]) -> dict[str, Any]:
    """The ``StaticConfig.to_dict()`` form of a flat saved static config."""
    s = resolved_static(saved)
    agent, env_id = s["agent"], s["env_id"]
    for name, value in FORCED[agent].items():
        if s[name] != value:
            raise Refused(f"agent {agent} with {name}={s[name]!r}")
    if agent not in OLD_HEAD and s["blr_every"] != BLOCK_STEPS:
        raise Refused(
            f"agent {agent} ran blocks of blr_every={s['blr_every']} env steps; "
            f"its block is {BLOCK_STEPS} now"
        )
    env_options = group_fields(envs.options_class(env_id))
    for name in ("size", "mapping"):
        if name not in env_options and s[name] is not None:
            raise Refused(f"env {env_id} with {name}={s[name]!r}")
    options = group_fields(FAMILIES[agent].Options)
    return {
        "env": {
            "env_id": env_id,
            "max_steps_in_episode": s["max_steps_in_episode"],
            "options": {name: s[name] for name in env_options},
        },
        "agent": agent,
        "options": {name: s[name] for name in options},
        **{name: s[name] for name in SHARED},
    }


def new_point(agent: str, saved: Mapping[str, Any]) -> dict[str, float]:
    """One point's ``HParams.flat()`` form: ``lr``, ``gamma`` and ``agent``'s own."""
    unknown = [name for name in saved if name not in OLD_HPARAMS]
    if unknown:
        raise Refused(f"a point has a field the old schema did not: {unknown[0]!r}")
    point = {**OLD_HPARAMS, **saved}
    names = ("lr", "gamma", *group_fields(FAMILIES[agent].HParams))
    return {name: float(point[name]) for name in names}


def new_run(run: Mapping[str, Any]) -> dict[str, Any]:
    """A run's config in the new form, checked to parse strictly."""
    static = new_static(run["static"])
    hparams = [new_point(static["agent"], hp) for hp in run["hparams"]]
    own = set(hparams[0])
    sweep = dict(run["sweep"])
    for name in sweep:
        if name not in own:
            raise Refused(f"sweeps {name!r}, not a hyperparameter of {static['agent']}")
    defaults = {
        name: RunSpec.__dataclass_fields__[name].default
        for name in SPEC_KEYS
        if name != "steps"
    }
    spec = {name: run.get(name, defaults.get(name)) for name in SPEC_KEYS}
    out = {
        "label": run["label"],
        "static": static,
        "hparams": hparams,
        "sweep": sweep,
        **spec,
    }
    again = RunPlan.from_config(out).config()
    if again != out:
        raise Refused("the rewritten config does not read back as itself")
    return out


def is_old(config: Mapping[str, Any]) -> bool:
    return any("env" not in run["static"] for run in config["runs"])


def migrate_folder(out: Path) -> tuple[dict, dict | None] | None:
    """``(config, summary)`` of ``out`` rewritten (``summary``: None without one);
    None when ``out`` is already in the new form. ``Refused`` names the run."""
    config = read_json(out / folder.CONFIG)
    if not is_old(config):
        return None
    runs = []
    for i, run in enumerate(config["runs"]):
        try:
            runs.append(new_run(run))
        except Refused as error:
            raise Refused(f"{out} run {i}: {error}") from None
    new = {**config, "runs": runs}
    summary = None
    if (out / folder.SUMMARY).exists():
        summary = read_json(out / folder.SUMMARY)
        for point in summary["points"]:
            run = runs[point["run"]]
            own = run["hparams"][point["point"]]
            cut = new_point(run["static"]["agent"], point["hparams"])
            if cut != own:
                raise Refused(
                    f"{out}: summary point {point['label']!r} is not its run's"
                )
            point["hparams"] = cut
    return new, summary


def main(argv: list[str]) -> int:
    roots = [Path(a) for a in argv] or [Path("results")]
    outs = sorted(p.parent for root in roots for p in root.glob("**/" + folder.CONFIG))
    done, refused = [], []
    for out in outs:
        try:
            rewritten = migrate_folder(out)
        except Refused as error:
            refused.append(str(error))
            continue
        if rewritten is not None:
            done.append((out, *rewritten))
    if refused:
        for line in refused:
            print(f"refused: {line}", file=sys.stderr)
        print(
            f"error: {len(refused)} folder(s) refused; nothing written", file=sys.stderr
        )
        return 2
    summaries = 0
    for out, config, summary in done:
        write_json(out / folder.CONFIG, config)
        if summary is not None:
            write_json(out / folder.SUMMARY, summary)
            summaries += 1
        folder.saved_config(out)  # reads back strictly
    print(
        f"rewrote {len(done)} config.json and {summaries} summary.json of "
        f"{len(outs)} folders"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
