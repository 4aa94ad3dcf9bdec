"""The command line: parsing, defaults, sweeps, bad input, and the files of a good run.

Bad input is checked in-process through ``experiments.command.run.main`` (no compile,
so fast);
one subprocess checks the real entry point's exit code and stderr, and one tiny sweep
runs end to end.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import xla_flags

from experiments import report as report_cli
from experiments.command import folder, keys, plan, plots, report
from experiments.command import run as run_cli
from experiments.tools import bench
from ipblr_jax import config as config_module
from ipblr_jax import envs
from ipblr_jax.agents import FAMILIES
from ipblr_jax.config import AGENTS
from ipblr_jax.harness.runner import RunSpec

TINY = [
    "env=CartPole",
    "buffer_size=2000",
    "blr_size=100",
    "warmup=200",
    "blr_every=200",
    "steps=1000",
    "feature_dim=16",
    "seeds=2",
    "eval_episodes=2",
    "max_steps_in_episode=100",
]


def subprocess_env(tmp_path_factory) -> dict[str, str]:
    """One device, CPU, and a compile cache shared by this test run's subprocesses."""
    cache = tmp_path_factory.getbasetemp() / "jax-compile-cache"
    return {
        **os.environ,
        "XLA_FLAGS": xla_flags(1),
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": str(cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }


def run_command(args, env, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments.run", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=Path(__file__).resolve().parents[1],
    )


def with_args(*extra: str) -> list[str]:
    """TINY with ``extra`` overriding the keys it names."""
    names = {word.split("=", 1)[0] for word in extra}
    return [w for w in TINY if w.split("=", 1)[0] not in names] + list(extra)


# TINY's BLR keys (blr_size, blr_every) are the BLR head's own: another agent's run
# drops them, and its block is the library's fixed one (2000 steps).
BLR_ONLY = ("blr_size", "blr_every")


def tiny_for(agent: str, *extra: str) -> list[str]:
    """TINY for ``agent`` (``extra`` may name a list of agents with it instead),
    without the BLR keys unless ``agent`` has a BLR head."""
    given = any(word.startswith("agent=") for word in extra)
    words = with_args(*extra) if given else with_args(f"agent={agent}", *extra)
    if "blr_every" in config_module.agent_keys(agent):
        return words
    return [w for w in words if w.split("=", 1)[0] not in BLR_ONLY]


def test_help_lists_every_key(capsys):
    assert run_cli.main(["--help"]) == 0
    text = capsys.readouterr().out
    for name in keys.KEYS:
        assert re.search(rf"^  {name}=", text, re.MULTILINE), name
    assert "seeds=5" in text and "chunk_blocks=5" in text and "resume=true" in text
    assert "sigma=1 (bdqn 0.1)" in text and "beta=1 (bdqn 100)" in text
    assert "lr=0.0003 (bootdqn 0.001; su 0.001)" in text
    assert "feature_dim=256 (su 64; bootdqn on DeepSea 50; su on DeepSea 20)" in text
    # the generic command knows no study: no tuned value is a default
    assert "tuned" not in text.split("defaults:")[0]
    assert "The studies' tuned values are not defaults here" in " ".join(text.split())
    assert run_cli.main(["lr=1", "-h"]) == 0


def test_overrides_and_defaults():
    parsed = plan.parse_plan(with_args("lr=1e-3", "activation=relu", "out=x"))
    (run,) = parsed.runs
    assert run.static.feature_dim == 16 and run.static.activation == "relu"
    assert run.static.env_id == "CartPole-v1" and run.hparams[0].lr == 1e-3
    assert run.spec.seeds == 2 and run.spec.steps == 1000 and run.spec.episodes == 0
    assert (run.spec.eval_every, run.spec.chunk_blocks) == (10_000, 5)
    options = run.static.options
    assert options.prior == "informative" and options.beta_rule == "paper"
    assert options.blr_every == run.static.block_steps == 200
    assert parsed.out == Path("x") and parsed.options.resume
    assert not parsed.options.overwrite and not parsed.options.keep_buffer

    # The paper preset: 1000 episodes, steps = episodes * the env's episode limit.
    (run,) = plan.parse_plan(["env=Acrobot"]).runs
    assert run.static.max_steps_in_episode == 500 and run.spec.seeds == 5
    assert (run.spec.episodes, run.spec.steps) == (1000, 500_000)
    (run,) = plan.parse_plan(["episodes=20"]).runs
    assert (run.spec.episodes, run.spec.steps) == (20, 20_000)
    assert plan.parse_plan(["buffer_size=1e5"]).runs[0].static.buffer_size == 100_000


def test_each_agent_takes_its_own_defaults_unless_set():
    # CartPole: each family's defaults and presets (bdqn's sigma and beta), no tuned
    # value: the studies pass theirs (experiments/paper/settings.py's TUNED, checked
    # against results/paper/tuning in test_paper).
    ipblr, bdqn, noisynet = plan.parse_plan(
        with_args("agent=[ipblr,bdqn,noisynet]", "steps=2200")
    ).runs
    own = ipblr.hparams[0].options
    assert (own.sigma, own.beta) == (1.0, 1.0)
    assert (bdqn.hparams[0].options.sigma, bdqn.hparams[0].options.beta) == (0.1, 100.0)
    assert bdqn.static.options.prior == "zero"
    assert bdqn.static.options.beta_rule == "fixed"
    assert noisynet.static.options.noisy_sigma_0 == 0.5
    # blr_size and blr_every are the BLR head's: noisynet runs blocks of 2000 steps
    assert noisynet.static.block_steps == 2000 and ipblr.static.block_steps == 200
    ipblr, bdqn = plan.parse_plan(with_args("agent=[ipblr,bdqn]", "sigma=0.5")).runs
    assert ipblr.hparams[0].options.sigma == bdqn.hparams[0].options.sigma == 0.5
    # The main job: ipblr's own sigma (no study's tuned value); dqn has only its own
    # (and the shared) keys.
    (ipblr,) = plan.parse_plan(["env=Acrobot"]).runs
    assert ipblr.hparams[0].options.sigma == 1.0
    (dqn,) = plan.parse_plan(["env=Acrobot", "agent=dqn"]).runs
    assert dqn.hparams[0].flat() == {
        "lr": 3e-4,
        "gamma": 0.99,
        "eps_start": 1.0,
        "eps_end": 0.01,
        "eps_decay_steps": 5000.0,
    }
    # Every env takes the presets; bootdqn takes bsuite's learning rate.
    ipblr, bdqn, bootdqn = plan.parse_plan(
        ["env=DeepSea", "size=10", "agent=[ipblr,bdqn,bootdqn]"]
    ).runs
    sigmas = (ipblr.hparams[0].options.sigma, bdqn.hparams[0].options.sigma)
    assert sigmas == (1.0, 0.1)
    assert bootdqn.hparams[0].lr == 1e-3
    # bsuite's boot_dqn on DeepSea, unless set; the other agents keep the paper's torso.
    boot = bootdqn.static
    assert (boot.hidden, boot.feature_dim, boot.activation) == (50, 50, "relu")
    assert (boot.batch_size, boot.buffer_size, boot.warmup) == (128, 10_000, 128)
    assert boot.target_period == 4 and boot.options.ensemble_size == 20
    # DeepSea's committed control computed the priors on each minibatch
    assert boot.options.prior_cache is False
    assert bootdqn.hparams[0].options.prior_scale == 5.0
    # On the paper's envs bootdqn's prior_scale is its default (the paper study passes
    # its tuning's), and its priors' values are cached (the library's default).
    (boot,) = plan.parse_plan(["env=CartPole", "agent=bootdqn"]).runs
    assert boot.hparams[0].options.prior_scale == 5.0 and boot.hparams[0].lr == 1e-3
    assert boot.static.options.prior_cache is True
    assert (ipblr.static.feature_dim, ipblr.static.batch_size) == (256, 64)
    (boot,) = plan.parse_plan(["env=DeepSea", "agent=bootdqn", "batch_size=32"]).runs
    assert boot.static.batch_size == 32 and boot.static.buffer_size == 10_000
    assert (
        plan.parse_plan(tiny_for("bootdqn", "lr=3e-4", "steps=2200"))
        .runs[0]
        .hparams[0]
        .lr
        == 3e-4
    )


def test_lists_make_sweeps_and_runs():
    parsed = plan.parse_plan(with_args("beta=[0.1,1]", "lr=[1e-3,3e-4]"))
    (run,) = parsed.runs  # one compiled call, H = 4, in the key table's order
    assert [(hp.lr, hp.options.beta) for hp in run.hparams] == [
        (1e-3, 0.1),
        (1e-3, 1.0),
        (3e-4, 0.1),
        (3e-4, 1.0),
    ]
    assert run.point_labels()[1] == "ipblr lr=0.001 beta=1"
    assert run.sweep == {"lr": (1e-3, 3e-4), "beta": (0.1, 1.0)}

    parsed = plan.parse_plan(with_args("feature_dim=[2,6]", "activation=[tanh,relu]"))
    assert [r.label for r in parsed.runs] == [
        "ipblr feature_dim=2 activation=tanh",
        "ipblr feature_dim=2 activation=relu",
        "ipblr feature_dim=6 activation=tanh",
        "ipblr feature_dim=6 activation=relu",
    ]
    # dqn has no prior: one dqn run, not two identical ones.
    parsed = plan.parse_plan(
        with_args("agent=[ipblr,dqn]", "prior=[informative,zero]", "steps=2200")
    )
    assert [r.label for r in parsed.runs] == [
        "ipblr prior=informative",
        "ipblr prior=zero",
        "dqn",
    ]
    assert re.fullmatch(r"results/CartPole-v1-ipblr\+dqn-[0-9a-f]{8}", str(parsed.out))
    # A static list on an agent's own key: one run per value, for the agents with it.
    parsed = plan.parse_plan(
        tiny_for("dqn", "agent=[bootdqn,dqn]", "ensemble_size=[2,4]", "steps=2200")
    )
    assert [r.label for r in parsed.runs] == [
        "bootdqn ensemble_size=2",
        "bootdqn ensemble_size=4",
        "dqn",
    ]
    sizes = [r.static.options.ensemble_size for r in parsed.runs[:2]]
    assert sizes == [2, 4]


def test_an_option_applies_to_the_listed_agents_that_have_it():
    """The rule for a list of agents: a key applies to those of them that have it, the
    others run as they are (once), and it is an error only when none of them has it."""
    ipblr, dqn = plan.parse_plan(
        with_args("agent=[ipblr,dqn]", "prior=zero", "steps=2200")
    ).runs
    assert ipblr.static.options.prior == "zero"
    assert (dqn.label, dqn.static.options) == ("dqn", FAMILIES["dqn"].options())
    (alone,) = plan.parse_plan(tiny_for("dqn", "steps=2200")).runs
    assert dqn.config() == alone.config()  # dqn as if the key were not given
    # a sweep over a key dqn lacks: ipblr's sweep, dqn one point
    ipblr, dqn = plan.parse_plan(
        with_args("agent=[ipblr,dqn]", "sigma=[1,3]", "steps=2200")
    ).runs
    assert ipblr.sweep == {"sigma": (1.0, 3.0)} and len(ipblr.hparams) == 2
    assert dqn.sweep == {} and len(dqn.hparams) == 1
    # draw: one key of two families (the BLR head's and noisynet's)
    runs = plan.parse_plan(
        with_args("agent=[ipblr,bdqn,noisynet,dqn]", "draw=episode", "steps=2200")
    ).runs
    assert [r.static.options.held_draw for r in runs] == [True, True, True, False]
    with pytest.raises(ValueError, match="prior does not apply to agent dqn"):
        plan.parse_plan(tiny_for("dqn", "agent=[dqn,noisynet]", "prior=zero"))


def test_every_key_belongs_to_its_owners_groups():
    """The keys are the groups' fields (the library's owners), and each preset key,
    on every env it names, one of its agent's."""
    shared = (*config_module.SHARED_STATIC, *config_module.SHARED_TRACED)
    assert set(shared) | {"agent"} <= set(keys.KEYS)
    for agent, family in FAMILIES.items():
        own = config_module.agent_keys(agent)
        assert set(own) <= set(keys.KEYS), agent
        assert not set(shared) & set(own), agent
        for env_id, values in family.presets.items():
            if env_id is not None:
                envs.resolve_env_id(env_id)  # a known env
            for name in values:
                assert name in shared or name in own, (agent, env_id, name)
            config_module.make_run_config(env_id or "CartPole", agent, **values)


# The library's constructors refuse what the command refuses, in the same line: a
# Python user's call, and the command's words (after TINY, for a BLR agent).
SAME_REFUSALS = [
    ("lr", {"lr": 0.0}, "ipblr"),
    ("gamma", {"gamma": 1.5}, "ipblr"),
    ("sigma", {"sigma": 0.0}, "ipblr"),
    ("beta", {"beta": -1.0}, "bdqn"),
    ("beta_prior_s0", {"beta_prior_s0": 0.0}, "ipblr"),
    ("eps_end", {"eps_end": 2.0}, "dqn"),
    ("eps_decay_steps", {"eps_decay_steps": -5.0}, "dqn"),
    ("prior_scale", {"prior_scale": -1.0}, "bootdqn"),
    ("noise_variance", {"noise_variance": 0.0}, "su"),
    ("another agent's key", {"sigma": 1.0}, "dqn"),
]


@pytest.mark.parametrize("case", SAME_REFUSALS, ids=[c[0] for c in SAME_REFUSALS])
def test_default_hparams_refuses_what_the_command_refuses(case, capsys):
    _, values, agent = case
    with pytest.raises(ValueError) as info:
        config_module.default_hparams(agent, **values)
    words = [f"{name}={value:g}" for name, value in values.items()]
    assert run_cli.main(tiny_for(agent, f"agent={agent}", "steps=2200", *words)) == 2
    assert capsys.readouterr().err == f"error: {info.value}\n"


@pytest.mark.parametrize(
    "values",
    [
        {"prior": "zero"},
        {"ensemble_size": 10},
        {"prior": "zero", "sigma": 1.0},
        {"size": 20},
        {"mapping": "seed"},
        {"max_steps_in_episode": 0},
        {"batch_size": 3000, "buffer_size": 2000},
    ],
    ids=str,
)
def test_make_run_config_refuses_what_the_command_refuses(values, capsys):
    """The command builds its static config through ``make_run_config``: the same
    one-line refusal, whether the key is another owner's or its value impossible."""
    with pytest.raises(ValueError) as info:
        config_module.make_run_config("CartPole", "dqn", **values)
    words = [f"{name}={value}" for name, value in values.items()]
    assert run_cli.main(tiny_for("dqn", "steps=2200", *words)) == 2
    assert capsys.readouterr().err == f"error: {info.value}\n"


def test_the_generic_command_knows_no_study():
    """No module of the command reads a study's tuned values: the main job runs
    ipblr's own sigma, and the command's plan equals the library's constructors over
    the family's presets."""
    (run,) = plan.parse_plan(["env=Acrobot"]).runs
    assert run.hparams == (config_module.default_hparams("ipblr"),)
    assert run.static == config_module.make_config("Acrobot")
    (run,) = plan.parse_plan(["env=DeepSea", "size=10", "agent=su"]).runs
    preset = FAMILIES["su"].preset("DeepSea-bsuite")
    static, traced = config_module.make_run_config("DeepSea", "su", size=10, **preset)
    assert run.static == static and traced == {"lr": 1e-3}
    assert run.hparams == (config_module.default_hparams("su", lr=1e-3),)


def test_default_out_hash_ignores_the_budget_only():
    def out(*extra):
        return plan.parse_plan(with_args(*extra)).out

    assert out("steps=1000") == out("steps=2000") == out("episodes=5")
    assert out("steps=1000") != out("feature_dim=8") != out("seed=1")


BAD_INPUTS = {
    "unknown key": (["foo=1"], "unknown key 'foo'; allowed: env,"),
    "misspelled key": (["feture_dim=3"], "did you mean 'feature_dim'?"),
    "synonym": (["learning_rate=3"], "did you mean 'lr'?"),
    "not key=value": (["CartPole"], "expected key=value"),
    "unknown env": (["env=CartPoll"], "unknown env 'CartPoll' (did you mean"),
    "continuous env": (["env=Pendulum-v1"], "has continuous actions"),
    "unknown agent": (["agent=ppo"], "agent must be one of ipblr, bdqn, noisynet, dqn"),
    "bad bool": (["resume=maybe"], "resume must be true or false"),
    "bool as a number": (
        ["keep_buffer=2"],
        "keep_buffer must be true or false, got '2'",
    ),
    "bool as yes": (["overwrite=yes"], "overwrite must be true or false, got 'yes'"),
    "bool list": (
        ["agent=bootdqn", "prior_cache=[true,2]"],
        "prior_cache must be true or false, got '[true,2]'",
    ),
    "static bool": (
        ["agent=bootdqn", "prior_cache=2"],
        "prior_cache must be true or false, got '2'",
    ),
    "seeds=abc": (["seeds=abc"], "seeds must be an integer, got 'abc'"),
    "steps=1.5": (["steps=1.5"], "steps must be an integer, got '1.5'"),
    "list on seeds": (["seeds=[1,2]"], "seeds takes one value, not a list"),
    "list on env": (["env=[CartPole,Acrobot]"], "env takes one value, not a list"),
    "list on out": (["out=[a,b]"], "out takes one value, not a list"),
    "seeds=0": (["seeds=0"], "seeds must be an integer >= 1, got 0"),
    "steps below warm-up": (
        ["steps=150"],
        "steps must be >= the warm-up of 200 steps, got 150",
    ),
    "sigma=0": (["sigma=0"], "sigma must be > 0"),
    "beta<0": (["beta=-1"], "beta must be > 0"),
    "lr=0": (["lr=0"], "lr must be > 0"),
    "lr sweep": (["lr=[1e-3,-1]"], "lr must be > 0, got -1.0"),
    "lr=nan": (["lr=nan"], "lr must be a finite number"),
    "batch_size=0": (["batch_size=0"], "batch_size must be an integer >= 1"),
    "gamma": (["gamma=1.5"], "gamma must be in [0, 1]"),
    "feature_dim=0": (["feature_dim=0"], "feature_dim must be an integer >= 1"),
    "num_iters<0": (["num_iters=-1"], "num_iters must be an integer >= 0"),
    "blr_size>buffer": (
        ["blr_size=3000"],
        "blr_size (3000) must not exceed buffer_size",
    ),
    "batch>buffer": (
        ["batch_size=3000"],
        "batch_size (3000) must not exceed buffer_size",
    ),
    "activation": (["activation=gelu"], "activation must be one of tanh, relu"),
    # An agent's or an env's own key elsewhere: build_group's one line.
    "prior on dqn": (
        ["agent=dqn", "prior=zero"],
        "prior does not apply to agent dqn; its options are eps_start, eps_end, "
        "eps_decay_steps",
    ),
    "ensemble_size on dqn": (
        ["agent=dqn", "ensemble_size=10"],
        "ensemble_size does not apply to agent dqn; its options are eps_start",
    ),
    "sigma sweep on dqn": (
        ["agent=dqn", "sigma=[1,3]"],
        "sigma does not apply to agent dqn; its options are",
    ),
    "eps_end on ipblr": (
        ["agent=ipblr", "eps_end=0.3"],
        "eps_end does not apply to agent ipblr; its options are prior, beta_rule,",
    ),
    "mask_prob on ipblr": (
        ["agent=ipblr", "mask_prob=0.5"],
        "mask_prob does not apply to agent ipblr",
    ),
    "noisy_sigma_0 on dqn": (
        ["agent=dqn", "noisy_sigma_0=0.3"],
        "noisy_sigma_0 does not apply to agent dqn",
    ),
    "draw on bootdqn": (
        ["agent=bootdqn", "draw=episode"],
        "draw does not apply to agent bootdqn; its options are ensemble_size, "
        "mask_prob, prior_cache, prior_scale",
    ),
    "size on CartPole": (
        ["env=CartPole", "size=20"],
        "size does not apply to env CartPole-v1; it has none",
    ),
    "mapping on Acrobot": (
        ["env=Acrobot", "mapping=seed"],
        "mapping does not apply to env Acrobot-v1",
    ),
    "none of the agents": (
        ["agent=[dqn,noisynet]", "prior=zero"],
        "dqn: prior does not apply to agent dqn",
    ),
    "in one of the runs": (["agent=[ipblr,dqn]", "gamma=-1"], "ipblr: gamma must be"),
    "twice": (["lr=1", "lr=2"], "lr is given twice"),
    "unreadable list": (["lr=[1,2"], "lr: cannot read '[1,2'"),
    "nested list": (["lr=[1,[2]]"], "lr: a list must look like [a,b,c]"),
    "empty value": (["seeds="], "seeds has no value"),
    "too big for memory": (
        ["seeds=1e5", "buffer_size=1e5"],
        "this run needs about",
    ),
}


@pytest.mark.parametrize("name", list(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_and_no_folder(name, tmp_path, capsys):
    extra, message = BAD_INPUTS[name]
    out = tmp_path / "out"
    args = with_args(*extra)
    if any(w in extra for w in ("agent=dqn", "agent=bootdqn", "agent=[dqn,noisynet]")):
        args = [w for w in args if w.split("=", 1)[0] not in BLR_ONLY]
    if not any(word.startswith("out=") for word in args):
        args.append(f"out={out}")
    assert run_cli.main(args) == 2
    captured = capsys.readouterr()
    assert message in captured.err
    assert len(captured.err.strip().splitlines()) == 1, captured.err
    assert captured.err.startswith("error: ") and "Traceback" not in captured.err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert run_cli.main(with_args(f"out={blocker / 'out'}")) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert run_cli.main(with_args(f"out={blocker}")) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert run_cli.main(with_args(f"out={locked / 'out'}")) == 2
        assert "is not writable" in capsys.readouterr().err


@pytest.mark.parametrize(
    "out",
    [
        "/proc/forbidden/run",
        "/dev/null/run",
        "{tmp}/" + "a" * 300,
        "{tmp}/x/" + "b" * 300,
    ],
)
def test_strange_out_paths_are_one_line_and_leave_nothing(out, tmp_path, capsys):
    out = out.format(tmp=tmp_path)
    assert run_cli.main(with_args(f"out={out}")) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []
    assert not os.path.exists("/proc/forbidden")


def test_memory_estimate_counts_the_state():
    from ipblr_jax.harness import resources

    (run,) = plan.parse_plan(with_args("seeds=3")).runs
    estimate = resources.memory_estimate(run.spec)
    parts = estimate["per_point"]
    # buffer: 2000 rows of obs and next obs (4 floats each), action, reward, terminated
    assert parts["buffer"] == 2000 * (4 * 4 * 2 + 4 + 4 + 1)
    # the agent's own, the BLR head: mean and stddev [2, 16], eigvecs [2, 16, 16], beta
    assert parts["agent"] == 4 * (2 * 16 * 2 + 2 * 16 * 16 + 1)
    assert parts["total"] == sum(v for k, v in parts.items() if k != "total")
    assert estimate["needed"] >= 3 * parts["total"]
    # dqn holds no head of its own, bootdqn its K frozen priors (one net each) and
    # the key that holds its episode's member (a threefry key: 8 bytes)
    (dqn,) = plan.parse_plan(tiny_for("dqn", "steps=2200")).runs
    assert resources.memory_estimate(dqn.spec)["per_point"]["agent"] == 0
    (boot,) = plan.parse_plan(tiny_for("bootdqn", "steps=2200")).runs
    boot_parts = resources.memory_estimate(boot.spec)["per_point"]
    assert boot_parts["agent"] == boot_parts["params"] // 2 + 8


def test_bad_input_through_the_entry_point(tmp_path, tmp_path_factory):
    out = tmp_path / "out"
    result = run_command(
        with_args("seeds=abc", f"out={out}"), subprocess_env(tmp_path_factory)
    )
    assert result.returncode == 2
    assert result.stderr.strip() == "error: seeds must be an integer, got 'abc'"
    assert not out.exists()


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    """A finished tiny sweep beta=[0.1,1], and how it was run."""
    out = tmp_path_factory.mktemp("sweep") / "out"
    args = with_args("beta=[0.1,1]", "lr=1e-3", "chunk_blocks=2", f"out={out}")
    env = subprocess_env(tmp_path_factory)
    result = run_command(args, env)
    assert result.returncode == 0, result.stderr
    return out, args, env, result


def test_sweep_is_one_compiled_call_with_its_files(sweep_run):
    out, _, _, result = sweep_run
    names = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert names == {
        "config.json",
        "checkpoint.npz",
        "metrics.npz",
        "summary.json",
        "curves.png",
    }
    metrics = np.load(out / "metrics.npz")
    assert metrics["episode_return"].shape[:2] == (2, 2)  # [H, S, E]
    assert metrics["loss"].shape == (2, 2, 4) and metrics["blr_failures"].shape == (
        2,
        2,
    )
    np.testing.assert_array_equal(metrics["hparams/beta"], [0.1, 1.0])
    assert "hparams/eps_end" not in metrics  # the agent's own hyperparameters only
    assert list(metrics["point_labels"]) == ["ipblr beta=0.1", "ipblr beta=1"]
    assert list(metrics["labels"]) == ["ipblr"]

    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["runs"]) == 1 and summary["runs"][0]["points"] == 2
    assert [p["hparams"]["beta"] for p in summary["points"]] == [0.1, 1.0]
    own = {"lr", "gamma", "sigma", "beta", "beta_prior_nu", "beta_prior_s0"}
    assert all(set(p["hparams"]) == own for p in summary["points"])
    for point in summary["points"]:
        for name in ("final_return", "eval_return", "episodes", "steps"):
            keys = {"mean", "std", "ci95", "iqm", "iqm_ci95", "n", "rough"}
            assert set(point[name]) == keys, name
            assert point[name]["rough"] and point[name]["n"] == 2
            assert len(point["per_seed"][name]) == 2
        assert point["steps_per_s"] > 0 and point["compile_s"] > 0
        assert point["steps"]["mean"] == 1000 and point["blr_failures"] == 0
    assert summary["blr_failures"] == 0
    machine = summary["machine"]
    assert machine["backend"] == jax.default_backend() and machine["devices"] >= 1
    assert machine["packages"]["jax"] == jax.__version__
    assert machine["packages"]["gymnax"] == importlib.metadata.version("gymnax")
    assert machine["cpu"] and machine["cpu_count"] >= 1

    config = json.loads((out / "config.json").read_text())
    (run,) = config["runs"]
    assert run["static"]["feature_dim"] == 16 and run["static"]["buffer_size"] == 2000
    assert run["static"]["env"] == {
        "env_id": "CartPole-v1",
        "max_steps_in_episode": 100,
        "options": {},
    }
    assert run["static"]["options"]["blr_every"] == 200
    assert [hp["lr"] for hp in run["hparams"]] == [1e-3, 1e-3]
    assert all(set(hp) == own for hp in run["hparams"])
    assert run["sweep"] == {"beta": [0.1, 1.0]}
    assert plan.RunPlan.from_config(run).config() == run  # reads back as itself
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "ipblr beta=0.1" in result.stdout and "ipblr beta=1" in result.stdout
    assert "step 1000/1000" in result.stderr  # the progress line, plain when not a tty


def test_finished_run_same_config_prints_summary(sweep_run, capsys):
    out, args, _, _ = sweep_run
    before = (out / "summary.json").stat().st_mtime_ns
    assert run_cli.main(args) == 0
    assert "holds this finished run" in capsys.readouterr().out
    assert (out / "summary.json").stat().st_mtime_ns == before


def test_finished_run_other_config_needs_overwrite(sweep_run, capsys):
    out, args, _, _ = sweep_run

    def replaced(word):
        name = word.split("=", 1)[0]
        return [w for w in args if not w.startswith(name + "=")] + [word]

    assert run_cli.main(replaced("beta=[0.1,2]")) == 2
    err = capsys.readouterr().err
    assert "holds a finished run with another config" in err and "overwrite=true" in err
    assert "beta[1]: 1.0 -> 2.0" in err and len(err.strip().splitlines()) == 1
    assert run_cli.main(replaced("steps=1200")) == 2  # a finished budget is config too
    assert "steps: 1000 -> 1200" in capsys.readouterr().err


def test_nonfinite_loss_stops_with_exit_3(tmp_path, tmp_path_factory):
    """dqn with lr = 1e30 overflows by construction, on any machine.

    Adam's first step moves every weight with a nonzero gradient by about lr, so dqn's
    linear head is ~1e30 after the first learning step (env step 200), its Q-values are
    ~1e30 times a sum of features that cancels exactly only by accident, and the next
    squared TD error overflows float32 (max 3.4e38). (ipblr's head is the BLR's, not
    Adam's: its Q = m^T tanh(...) stays bounded, so whether lr = 1e30 gives a NaN
    there depends on rounding in the torso.)
    """
    out = tmp_path / "out"
    args = tiny_for(
        "dqn", "lr=[1e-3,1e30]", "chunk_blocks=1", "steps=4200", f"out={out}"
    )
    result = run_command(args, subprocess_env(tmp_path_factory))
    assert result.returncode == 3, result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("error: non-finite loss at env steps 200-2200")
    assert "seed index 0" in line and "hyperparameter point 1 (lr=1e+30" in line
    assert (out / "checkpoint.npz").exists() and not (out / "summary.json").exists()

    # nonfinite=record resumes that checkpoint (it only decides whether a run stops)
    # and runs the diverged point on to the budget; the summary says where it diverged.
    assert run_cli.main([*args, "nonfinite=record"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    healthy, diverged = summary["points"]
    assert (
        healthy["diverged"] == 0 and healthy["per_seed"]["diverged_step"] == [None] * 2
    )
    steps = diverged["per_seed"]["diverged_step"]
    assert steps[0] == 200  # the seed the stop named, at the block it named
    assert diverged["diverged"] == sum(v is not None for v in steps) >= 1
    metrics = np.load(out / "metrics.npz")
    assert np.isfinite(metrics["loss"][0]).all() and metrics["block_step"][-1] == 2200
    assert not np.isfinite(metrics["loss"][1, 0, 1:]).any()  # NaN ever after
    for returns, count in zip(
        metrics["episode_return"][1], metrics["episode_count"][1], strict=True
    ):
        assert count > 0 and np.isfinite(returns[:count]).all()
    with pytest.raises(
        ValueError, match="nonfinite must be one of stop, record, got 'x'"
    ):
        plan.parse_plan(with_args("nonfinite=x"))


def test_bootstrap_intervals_are_the_same_every_time():
    values = list(np.arange(10.0) ** 1.5)
    np.random.seed(5)
    outside = np.random.get_state()[1].copy()
    assert report.interval(values) == report.interval(values)
    np.testing.assert_array_equal(np.random.get_state()[1], outside)  # restored


def test_summary_statistics_match_an_independent_bootstrap():
    values = [1.0, 2.0, 3.0, 4.0, 10.0, float("nan")]
    stats = report.interval(values)
    assert stats["mean"] == 4.0 and stats["n"] == 5 and stats["rough"]
    assert stats["std"] == np.std([1, 2, 3, 4, 10], ddof=1)
    # IQM of 5 values: the mean of the middle 50% (rliable trims 25% each side)
    assert stats["iqm"] == pytest.approx(np.mean([2.0, 3.0, 4.0]), abs=0.4)
    # a plain NumPy percentile bootstrap of the mean agrees with rliable's, to one
    # step of the discrete bootstrap distribution (means of 5 values: multiples of 0.2)
    rng = np.random.default_rng(0)
    x = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    means = x[rng.integers(0, 5, size=(20_000, 5))].mean(axis=1)
    np.testing.assert_allclose(
        stats["ci95"], np.percentile(means, [2.5, 97.5]), atol=0.21
    )
    assert report.interval([5.0])["ci95"] == [5.0, 5.0]
    assert report.interval([float("nan")])["mean"] is None
    assert not report.interval(np.arange(10.0))["rough"]
    np.testing.assert_allclose(
        plots.moving_average(np.arange(4.0), 2), [0, 0.5, 1.5, 2.5]
    )
    low, high = report.band(np.stack([x, x + 1], axis=0))  # [X=2, S=5]
    assert low.shape == high.shape == (2,) and np.all(high - low > 0)
    np.testing.assert_allclose(high[1] - high[0], 1.0, atol=0.5)  # resampled apart


def test_intervals_are_rliables_bit_for_bit():
    """The vectorized bootstrap draws rliable's resamples and takes its percentiles."""
    from rliable import library, metrics

    def mean_and_iqm(scores):
        return np.array([metrics.aggregate_mean(scores), metrics.aggregate_iqm(scores)])

    def rliable(scores, func, reps):
        with report.seeded_numpy(), warnings.catch_warnings():
            warnings.simplefilter(
                "ignore", FutureWarning
            )  # arch deprecates RandomState
            return library.get_interval_estimates(
                {"x": scores}, func, reps=reps, random_state=np.random.RandomState(0)
            )

    rng = np.random.default_rng(2024)
    for n, ties in [(2, False), (5, False), (7, True), (20, False)]:
        x = rng.normal(size=n) * 100
        x = np.round(x / 50) if ties else x
        points, intervals = rliable(x[:, None], mean_and_iqm, 500)
        stats = report.interval(x, reps=500)
        assert [stats["mean"], stats["iqm"]] == list(points["x"]), n
        assert stats["ci95"] == list(intervals["x"][:, 0]), n
        assert stats["iqm_ci95"] == list(intervals["x"][:, 1]), n
    # a band over more points than one block of resamples holds: [X, S]
    y = rng.normal(size=(20_000, 10))  # blocks of 20 resamples
    _, intervals = rliable(y.T, lambda scores: scores.mean(axis=0), 30)
    low, high = report.band(y, reps=30)
    assert list(low) == list(intervals["x"][0]) and list(high) == list(
        intervals["x"][1]
    )


def test_equal_seeds_give_rliables_interval_without_resampling():
    """Seeds that all agree: the shortcut's numbers are rliable's, bit for bit."""
    from rliable import library, metrics

    def mean_and_iqm(scores):
        return np.array([metrics.aggregate_mean(scores), metrics.aggregate_iqm(scores)])

    for value in (0.1, 1234.0):
        x = np.full(7, value)
        points, intervals = library.get_interval_estimates(
            {"x": x[:, None]}, mean_and_iqm, reps=200
        )
        stats = report.interval(x)
        assert [stats["mean"], stats["iqm"]] == list(points["x"])
        assert stats["ci95"] == list(intervals["x"][:, 0])
        assert stats["iqm_ci95"] == list(intervals["x"][:, 1])
        assert stats["n"] == 7
    y = np.tile(np.array([[0.3], [2.0]]), (1, 4))  # [X=2, S=4], equal over seeds
    _, band_intervals = library.get_interval_estimates(
        {"y": y.T}, lambda scores: scores.mean(axis=0), reps=200
    )
    low, high = report.band(y)
    assert list(low) == list(band_intervals["y"][0])
    assert list(high) == list(band_intervals["y"][1])
    # one seed apart from the rest: resampled as before, a real interval
    assert report.interval([1.0] * 6 + [2.0])["ci95"][1] > 1.0


def test_overwrite_replaces_a_finished_run(sweep_run, tmp_path):
    out, args, env, _ = sweep_run
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    args = [w for w in args if not w.startswith(("out=", "beta="))]
    result = run_command([*args, "beta=[0.5,2]", f"out={copy}", "overwrite=true"], env)
    assert result.returncode == 0, result.stderr
    summary = json.loads((copy / "summary.json").read_text())
    assert [p["hparams"]["beta"] for p in summary["points"]] == [0.5, 2.0]


@pytest.mark.parametrize(
    "damage, field",
    [
        (lambda run: run["static"].update(size=None), "unknown field 'size'"),
        (lambda run: run["static"].pop("options"), "no field 'options'"),
        (lambda run: run["static"]["options"].update(eps_end=0.1), "eps_end does not"),
        (lambda run: run["hparams"][0].update(eps_end=0.1), "eps_end does not apply"),
        (lambda run: run["hparams"][0].pop("sigma"), "no field 'sigma'"),
        (lambda run: run.pop("nonfinite"), "run config has no field 'nonfinite'"),
        (lambda run: run["static"]["env"].update(env_id="Nope"), "env_id 'Nope'"),
    ],
)
def test_a_config_that_does_not_parse_is_one_line_naming_it(
    sweep_run, tmp_path, capsys, damage, field
):
    """A folder whose config.json is not today's schema: one line naming the file and
    the field, exit 2, nothing in the folder written or deleted."""
    out, args, _, _ = sweep_run
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    config = json.loads((copy / "config.json").read_text())
    damage(config["runs"][0])
    (copy / "config.json").write_text(json.dumps(config))
    before = {p.name: p.read_bytes() for p in copy.iterdir()}
    args = [w for w in args if not w.startswith("out=")] + [f"out={copy}"]
    assert run_cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {copy / 'config.json'} cannot be read: run 0: ")
    assert field in err and len(err.strip().splitlines()) == 1, err
    assert {p.name: p.read_bytes() for p in copy.iterdir()} == before
    with pytest.raises(ValueError, match=field.replace("(", r"\(")):
        folder.saved_config(copy)


def test_every_committed_config_parses_strictly():
    """Every results/**/config.json reads back as itself, run by run."""
    root = Path(__file__).resolve().parents[1] / "results"
    paths = sorted(root.glob("**/config.json"))
    assert len(paths) >= 200
    for path in paths:
        config = json.loads(path.read_text())
        folder.check_config(config)
        for run in config["runs"]:
            assert plan.RunPlan.from_config(run).config() == run, path


def test_benchmark_plans_one_run_per_agent():
    runs, floor, mode = bench.parse(
        with_args("beta=[0.1,1]", "steps=20000", "episodes=0")
    )
    (run,) = runs
    assert mode is None
    assert len(run.hparams) == 2 and run.spec.steps == 20_000 and run.spec.episodes == 0
    assert run.spec.seeds == 2 and run.static.feature_dim == 16 and not floor
    no_steps = [w for w in with_args("agent=all", "floor=true") if "steps=" not in w]
    no_steps = [w for w in no_steps if w.split("=", 1)[0] not in BLR_ONLY]
    runs, floor, _ = bench.parse(no_steps)
    assert [r.static.agent for r in runs] == list(AGENTS)
    assert floor and runs[0].spec.steps == bench.DEFAULT_STEPS
    runs, _, _ = bench.parse(with_args("agent=[dqn,ipblr]", "deepsea=20", "steps=2200"))

    def size(run):
        return getattr(run.static.env.options, "size", None)

    assert [(r.static.agent, size(r), r.static.buffer_size) for r in runs] == [
        ("dqn", None, runs[0].static.buffer_size),
        ("ipblr", None, runs[0].static.buffer_size),
        ("dqn", 20, bench.DEEPSEA_BUFFER),
        ("ipblr", 20, bench.DEEPSEA_BUFFER),
    ]
    assert runs[2].static.env.options.mapping == "seed"
    assert runs[1].static.options.blr_every == 200  # the BLR keys go to ipblr only
    with pytest.raises(ValueError, match="feature_dim takes one value in a benchmark"):
        bench.parse(with_args("feature_dim=[2,6]"))
    with pytest.raises(ValueError, match="unknown key 'out'"):
        bench.parse(with_args("out=x"))
    with pytest.raises(ValueError, match="floor must be true or false"):
        bench.parse(with_args("floor=maybe"))
    assert bench.parse(with_args("profile=true"))[2] == "profile"
    for pair in (("floor=true", "scale=true"), ("scale=true", "profile=true")):
        with pytest.raises(ValueError, match="floor, scale and profile are three"):
            bench.parse(with_args(*pair))


def test_scaling_table_times_each_point_count(monkeypatch, capsys):
    monkeypatch.setattr(bench, "SCALE_POINTS", (1, 3))
    words = [
        w for w in with_args("scale=true", "steps=600") if not w.startswith("seeds")
    ]
    assert bench.main(words) == 0
    report = json.loads(capsys.readouterr().out.splitlines()[-1])
    rows = report["scale"]["ipblr"]
    assert [r["points"] for r in rows] == [1, 3]
    assert all(r["steps_per_s"] > 0 for r in rows)
    parts = rows[0]["bytes_per_point"]
    assert parts["total"] == sum(v for k, v in parts.items() if k != "total")
    assert rows[1]["state_mb"] == pytest.approx(3 * rows[0]["state_mb"])


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="Linux only")
def test_peak_memory_is_each_runs_own():
    """A big array freed before the reset does not count in the next run's peak."""
    big = np.ones(200 * 2**20 // 8)  # 200 MB, touched
    with_big = bench._peak_memory_mb()
    del big
    bench._reset_peak_memory()
    assert bench._peak_memory_mb() < with_big - 150


def test_table_of_a_finished_run(sweep_run, capsys, tmp_path):
    out, _, _, _ = sweep_run
    assert report_cli.main([str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 + 2  # header, rule, one row per sweep point
    assert all(line.count(" / ") == 2 * 1 for line in lines[2:])  # 2 seeds each
    assert report_cli.main([str(tmp_path)]) == 2
    assert "no finished run" in capsys.readouterr().err


# --------------------------------------------------------------------------- budgets


@pytest.mark.parametrize("agent", list(FAMILIES))
@pytest.mark.parametrize(
    "words",
    [
        ("env=DeepSea", "size=10", "episodes=200"),
        ("env=CartPole", "steps=1500"),
    ],
)
def test_a_budget_shorter_than_one_block_runs_one_short_block(agent, words):
    """Any budget of at least the warm-up plans, for every agent: one short block
    after the warm-up, ending on the budget (DeepSea N = 10: 200 episodes of 10
    steps; CartPole: 1,500 steps), at every agent's own warm-up."""
    (run,) = plan.parse_plan([*words, f"agent={agent}"]).runs
    spec = run.spec
    budget = 2000 if "env=DeepSea" in words else 1500
    assert spec.steps == budget and spec.total_steps == budget
    assert spec.num_blocks == 1
    assert spec.block_steps == budget - run.static.warmup < run.static.block_steps


def test_a_budget_of_whole_blocks_keeps_its_rounding():
    """A budget that holds a block rounds up to whole chunks of whole blocks, as it
    always has; only a budget shorter than one block gets a short block."""
    static = config_module.make_config("CartPole", "dqn", warmup=1000)
    hp = (config_module.default_hparams("dqn"),)
    for steps, total in ((3000, 3000), (3500, 5000), (11_000, 11_000)):
        spec = RunSpec(static, hp, seeds=1, steps=steps, episodes=0)
        assert (spec.block_steps, spec.total_steps) == (2000, total), steps
    warm = RunSpec(static, hp, seeds=1, steps=1000, episodes=0)
    assert (warm.num_blocks, warm.num_chunks, warm.total_steps) == (0, 0, 1000)
