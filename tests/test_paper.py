"""The figure commands (``experiments.paper``), the reproduction report and notebook,
on a tiny CartPole fixture made by the commands themselves."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pytest

from experiments import deepsea, paper
from experiments.command import report
from experiments.command.keys import flat_static
from experiments.deepsea import control as deepsea_control
from experiments.deepsea import measures as deepsea_measures
from experiments.deepsea import report as deepsea_report
from experiments.deepsea import settings as deepsea_settings
from experiments.figures import parts, suite
from experiments.paper import figures, measures, rules, settings, tables, verdicts
from experiments.paper import report as paper_report
from experiments.paper import series as paper_series

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "paper"
sys.path.insert(0, str(ROOT / "tests"))
from make_paper_fixture import (  # noqa: E402 (tests/ is on the path from here)
    DEEPSEA_RUNS,
    DEEPSEA_SCALE,
    DEEPSEA_TINY,
    SCALE,
    TINY,
)


def paper_command(figure: str, root: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments.paper", figure, f"root={root}", *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )


@pytest.fixture(scope="module")
def paper_root(tmp_path_factory) -> Path:
    """A copy of the committed fixture: every figure on CartPole, tiny, 2 seeds
    (``python tests/make_paper_fixture.py`` makes it with the figure commands)."""
    root = tmp_path_factory.mktemp("paper") / "paper"
    shutil.copytree(FIXTURE, root)
    return root


def test_fixture_is_what_todays_commands_make(paper_root, capsys):
    """Each fixture folder holds a finished run of exactly its cell's config."""
    for figure in settings.FIGURES:
        code = paper.main([figure, f"root={paper_root}", *SCALE, *TINY, "dry_run=true"])
        out = capsys.readouterr().out
        assert code == 0
        lines = out.splitlines()
        assert lines and all(line.startswith("[finished]") for line in lines), out


def test_passed_words_go_to_the_cells_whose_agent_has_the_key():
    """A word given to a figure command: every cell takes a shared key, and an
    agent's own key goes to the cells of the agents that have it, so that one tiny
    protocol (blr_every=32) serves the dqn cells too."""
    ipblr = suite.Cell("f", "a", ("env=CartPole", "agent=ipblr"))
    dqn = suite.Cell("f", "b", ("env=CartPole", "agent=dqn"))
    passed = ["blr_every=32", "eps_end=0.1", "hidden=8"]
    assert suite.with_overrides(ipblr, {}, passed).words == (
        "env=CartPole",
        "agent=ipblr",
        "blr_every=32",
        "hidden=8",
    )
    assert suite.with_overrides(dqn, {}, passed).words == (
        "env=CartPole",
        "agent=dqn",
        "eps_end=0.1",
        "hidden=8",
    )


def test_grid_follows_the_protocol(paper_root):
    tuning = settings.resolved("tuning", paper_root, ["CartPole"])
    assert [c.name for c in tuning] == [f"CartPole-{a}" for a in suite.PAPER_AGENTS]
    assert all("seed=0" in c.words and "episodes=300" in c.words for c in tuning)
    cells = settings.resolved("fig2", paper_root, ["CartPole"], blr_size=32)
    fig2 = {c.name: c for c in cells}
    assert list(fig2) == [
        "CartPole-ipblr",
        "CartPole-bdqn",
        "CartPole-bdqn-reference",
        "CartPole-noisynet",
        "CartPole-dqn",
    ]
    for name, cell in fig2.items():  # reported seeds never overlap the tuning seeds
        assert {"seed=10000", "episodes=1000"} <= set(cell.words)
        seeds = 20 if ("fig2", name) in settings.MORE_SEEDS else 10
        assert f"seeds={seeds}" in cell.words

    def best(agent, name):  # the winner, read independently of settings.tuned
        out = paper_root / "tuning" / f"CartPole-{agent}"
        summary = json.loads((out / "summary.json").read_text())
        means = [p["final_return"]["mean"] for p in summary["points"]]
        point = summary["points"][int(np.argmax(means))]
        if name in point["hparams"]:
            return point["hparams"][name]
        config = json.loads((out / "config.json").read_text())
        return flat_static(config["runs"][point["run"]]["static"])[name]

    sigma = best("ipblr", "sigma")
    assert f"sigma={sigma:g}" in fig2["CartPole-ipblr"].words
    bdqn = sorted({sigma, best("bdqn", "sigma")})
    if len(bdqn) > 1:
        listed = "sigma=[" + ",".join(f"{s:g}" for s in bdqn) + "]"
    else:
        listed = f"sigma={sigma:g}"
    assert listed in fig2["CartPole-bdqn"].words  # the paper form and the tuned form
    reference = fig2["CartPole-bdqn-reference"].words
    assert "blr_size=320" in reference
    assert f"sigma={best('bdqn', 'sigma'):g}" in reference
    noisy = best("noisynet", "noisy_sigma_0")
    assert f"noisy_sigma_0={noisy:g}" in fig2["CartPole-noisynet"].words
    fig4a = settings.resolved("fig4a", paper_root)
    assert "beta=[0.1,1,10000]" in fig4a[0].words  # 100 is the ablation's cell
    fig3 = settings.resolved("fig3", paper_root, ["CartPole"])
    assert len(fig3) == 7 and all("seeds=5" in c.words for c in fig3)
    every = [
        c.out(paper_root)
        for f in settings.FIGURES
        for c in settings.resolved(f, paper_root, ["CartPole"])
    ]
    assert len(every) == len(set(every))


def test_cells_ran_at_their_seed_count_and_config(paper_root):
    for figure in settings.FIGURES:
        for cell in settings.resolved(figure, paper_root, ["CartPole"], blr_size=32):
            out = cell.out(paper_root)
            summary = json.loads((out / "summary.json").read_text())
            assert all(
                len(p["per_seed"]["final_return"]) == 2 for p in summary["points"]
            )
            config = json.loads((out / "config.json").read_text())
            static = config["runs"][0]["static"]
            assert static["hidden"] == 8
            assert static["env"]["max_steps_in_episode"] == 16
            blr = "blr_every" in static["options"]  # TINY's BLR keys: BLR cells only
            assert static["options"].get("blr_every", 32) == 32 and (
                blr == (static["agent"] in ("ipblr", "bdqn"))
            )
            if cell.name.endswith("-reference"):
                assert static["options"]["blr_size"] == 320  # 10 x the M in effect


def test_a_figure_runs_skips_finished_cells_and_resumes(paper_root, tmp_path):
    """fig4a from scratch (one cell), then nothing to do, then one cell resumed."""
    root = tmp_path / "paper"
    shutil.copytree(paper_root, root)
    shutil.rmtree(root / "fig4a")
    ran = paper_command("fig4a", root, *SCALE, *TINY)
    assert ran.returncode == 0, ran.stderr[-2000:]
    assert ran.stdout.count("== ") == 1 and "[new]" in ran.stdout
    cell = root / "fig4a" / "CartPole-ipblr-fixed"
    # The committed cell's numbers were made on another machine (or compile mode):
    # the command is the same, its numbers are compared with this test run's own.
    committed = json.loads(
        (paper_root / "fig4a" / cell.name / "config.json").read_text()
    )
    config = json.loads((cell / "config.json").read_text())
    words = [
        sorted(w for w in c["command"] if not w.startswith("out="))
        for c in (config, committed)
    ]
    assert words[0] == words[1]  # the same words, whatever their order
    fresh = dict(np.load(cell / "metrics.npz"))
    again = paper_command("fig4a", root, *SCALE, *TINY)
    assert again.returncode == 0 and "== " not in again.stdout
    assert again.stdout.startswith("[finished]")
    (cell / "summary.json").unlink()
    resumed = paper_command("fig4a", root, *SCALE, *TINY)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "[resumable]" in resumed.stdout and resumed.stdout.count("== ") == 1
    assert (cell / "summary.json").is_file()
    for name, values in np.load(cell / "metrics.npz").items():
        np.testing.assert_array_equal(values, fresh[name], name)


@pytest.mark.parametrize(
    "words, message",
    [
        (["fig9"], "unknown figure 'fig9'; one of: tuning, fig2"),
        (["fig2", "agent=dqn"], "agent is set by the figure (fig2)"),
        (
            ["fig2", "envs=[Pong]"],
            "fig2 runs on Acrobot, CartPole, MountainCar; not on Pong",
        ),
        (["fig2", "sigmaa=1"], "unknown key 'sigmaa'"),
        (["fig2"], "no finished tuning run in"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(words, message, tmp_path, capsys):
    code = paper.main([*words, f"root={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir())  # nothing written


def test_report_on_the_fixture(paper_root, monkeypatch):
    monkeypatch.setattr(measures, "REPS", 100)  # the statistics' code, fewer draws
    path = paper_report.write_report(paper_root)
    text = path.read_text()
    for claim in "abcdef":  # each rule in words, before its claim's first table
        section = text.split(f"## ({claim})")[1].split("\n## ")[0]
        rule = "\n".join(rules.paragraph(claim))
        assert " ".join(rule.split()) == rules.RULES[claim]
        assert section.index(rule) < section.index("\n|")
        (why,) = [line for line in section.splitlines() if line.startswith("Why: ")]
        assert "**Verdict: " in section.split(why)[0].splitlines()[-1]
    verdicts = text.split("## Verdicts")[1]
    assert "| claim | verdict | first 5 seeds alone | why |" in verdicts
    rows = [line for line in verdicts.splitlines() if line.startswith("| (")]
    assert len(rows) == 6 and all(row.count(" | ") == 3 for row in rows)
    # CartPole alone: the claims over several envs stay pending
    assert all(
        "pending" in row
        for row in rows
        if row.startswith(("| (a)", "| (b)", "| (c)", "| (e)", "| (f)"))
    )
    for name in figures.FIGURE_TITLES:
        assert (paper_root / "figures" / f"{name}.png").stat().st_size > 1000
    assert "| CartPole | ipblr | 2 |" in text  # the series' seed count, from metrics


def test_measures_against_a_hand_computation():
    returns = np.stack([np.arange(300.0), np.r_[np.full(150, 10.0), np.full(150, 4.0)]])
    series = paper_series.Series("x", "CartPole", "fig2", "x")
    data = paper_series.Data(
        series,
        returns,
        None,
        np.cumsum(np.ones_like(returns), axis=1),
        np.zeros(1),
        {},
        0.0,
        np.array([-1, -1]),
    )
    np.testing.assert_allclose(data.measure("final_return"), [249.5, 4.0])
    np.testing.assert_allclose(data.measure("jumpstart"), [49.5, 10.0])
    np.testing.assert_allclose(data.measure("auc"), [149.5, 7.0])
    np.testing.assert_allclose(data.measure("degradation"), [0.0, 6.0])
    np.testing.assert_allclose(data.measure("steps"), [300.0, 300.0])


def test_tables_name_the_diverged_seeds():
    returns = np.tile(np.arange(200.0), (3, 1))
    ends = np.cumsum(np.ones_like(returns), axis=1)

    def data(name, diverged):
        series = paper_series.Series(name, "CartPole", "fig4a", name)
        d = paper_series.Data(
            series, returns, None, ends, np.zeros(1), {}, 0.0, diverged
        )
        return series, d

    a, da = data("calm", np.array([-1, -1, -1]))
    b, db = data("wild", np.array([-1, 313000, 40000]))
    lines = tables.measures_table(
        {paper_series.key(a): da, paper_series.key(b): db}, [a, b], ["final_return"]
    )
    (note,) = [line for line in lines if line.startswith("Diverged")]
    assert "CartPole/wild: 2 of 3 seeds (first at env step 40,000)" in note
    assert "calm" not in note


def test_comparison_outcomes():
    low = np.arange(10.0)
    high = low + 100
    assert report.compare(high, low)["outcome"] == "better"
    assert report.compare(low, high)["outcome"] == "worse"
    assert report.compare(low, high, lower_is_better=True)["outcome"] == "better"
    assert report.compare(low, low + 0.5)["outcome"] == "tie"
    assert verdicts.pair_verdict(["better", "better"]) == "holds"
    assert verdicts.pair_verdict(["better", "tie"]) == "partly"
    assert verdicts.pair_verdict(["tie", "worse"]) == "does not hold"


PAPER = verdicts.PAPER_BASELINES


def fake_comparisons(monkeypatch, outcomes: dict[str, dict[str, str]], x="ipblr"):
    """``verdicts.comparisons`` answering from a hand-made table, ``{env: {y:
    outcome}}`` for X = ``x``; a pair not in it is a series not finished."""

    def fake(data, pairs, measure, seeds=None):
        rows = []
        for a, b in pairs:
            env, y = b.split("/", 1)
            if a == f"{env}/{x}" and y in outcomes.get(env, {}):
                o = outcomes[env][y]
                rows.append({"x": a, "y": b, "measure": measure, "outcome": o})
        return rows

    monkeypatch.setattr(verdicts, "comparisons", fake)


def envs_table(**special) -> dict[str, dict[str, str]]:
    """ipblr better than every baseline, dqn included, on every env, but where
    ``special`` says: ``Acrobot={"noisynet": "tie"}``."""
    table = {}
    for env in settings.ENVS:
        table[env] = {b: "better" for b in (*PAPER, "dqn")}
        table[env].update(special.get(env, {}))
    return table


def test_claim_a_is_best_per_env_against_the_papers_baselines(monkeypatch):
    # a tie with the best baseline is still best; dqn better everywhere changes nothing
    dqn = {"dqn": "worse"}
    table = envs_table(
        Acrobot={"noisynet": "tie", **dqn}, CartPole=dqn, MountainCar=dqn
    )
    fake_comparisons(monkeypatch, table)
    rows, verdict, reason = verdicts.claim_a({}, [])
    assert len(rows) == 15 and verdict == "holds"
    assert (
        reason
        == "best on all 3 envs; dqn, not run in the paper, beats it on all 3 envs"
    )
    # best on 2 of 3
    table["MountainCar"]["noisynet"] = "worse"
    table["MountainCar"]["bdqn tuned"] = "tie"
    assert verdicts.claim_a({}, [])[1:] == (
        "partly",
        "best on 2 of 3 envs (Acrobot, CartPole); beaten on MountainCar by noisynet; "
        "dqn, not run in the paper, beats it on all 3 envs",
    )
    # best on none: every env has a paper baseline that beats it
    table["Acrobot"]["bdqn reference"] = "worse"
    table["CartPole"].update({"noisynet": "worse", "bdqn paper": "worse"})
    table["CartPole"]["dqn"] = "tie"
    assert verdicts.claim_a({}, [])[1:] == (
        "does not hold",
        "best on none of 3 envs; beaten on Acrobot by bdqn reference, on CartPole by "
        "bdqn paper and noisynet, on MountainCar by noisynet; dqn, not run in the "
        "paper, beats it on Acrobot and MountainCar",
    )


def test_claim_a_waits_for_the_papers_baselines_not_for_dqn(monkeypatch):
    table = envs_table()
    del table["CartPole"]["dqn"]  # dqn not finished: the verdict stands, unnamed
    fake_comparisons(monkeypatch, table)
    assert verdicts.claim_a({}, [])[1:] == (
        "holds",
        "best on all 3 envs; dqn, not run in the paper, beats it on no env",
    )
    del table["CartPole"]["bdqn reference"]  # a paper baseline missing: pending
    assert verdicts.claim_a({}, [])[1:] == ("pending", verdicts.PENDING)


def test_claim_b_counts_the_papers_baselines_and_states_dqn(monkeypatch):
    table = envs_table(
        Acrobot={"dqn": "worse"}, CartPole={"dqn": "worse"}, MountainCar={"dqn": "tie"}
    )
    fake_comparisons(monkeypatch, table)
    rows, verdict, parts, reason = verdicts.claim_b({}, [])
    assert len(rows) == 30 and (verdict, parts) == ("holds", ["holds", "holds"])
    assert reason == (
        "jumpstart better in 12 of 12 comparisons, worse in none; degradation better "
        "in 12 of 12 comparisons, worse in none; dqn, not run in the paper, beats it "
        "on jumpstart on Acrobot and CartPole, on degradation on Acrobot and CartPole"
    )
    table["Acrobot"]["noisynet"] = "worse"
    assert verdicts.claim_b({}, [])[1:3] == ("partly", ["partly", "partly"])
    reason = verdicts.claim_b({}, [])[3]
    assert "better in 11 of 12 comparisons, worse in 1 (Acrobot/noisynet)" in reason
    for env in settings.ENVS:
        table[env].update({b: "tie" for b in PAPER})
    assert verdicts.claim_b({}, [])[1] == "does not hold"


@pytest.mark.parametrize(
    "outcomes, verdict",
    [
        (("better", "better", "tie"), "holds"),
        (("better", "better", "worse"), "partly"),
        (("better", "tie", "tie"), "partly"),
        (("better", "worse", "tie"), "does not hold"),  # no more better than worse
        (("better", "worse", "worse"), "does not hold"),
        (("tie", "tie", "tie"), "does not hold"),
    ],
)
def test_claim_c_is_mostly_better_on_the_tuned_form(monkeypatch, outcomes, verdict):
    forms = ("bdqn paper", "bdqn tuned", "bdqn reference")

    def fake(data, pairs, measure, seeds=None):
        envs = dict(zip(settings.ENVS, outcomes, strict=True))
        return [{"x": x, "y": y, "outcome": envs[x.split("/")[0]]} for x, y in pairs]

    monkeypatch.setattr(verdicts, "comparisons", fake)
    rows, got, reason = verdicts.claim_c({}, [])
    assert len(rows) == 3 * len(forms) and got == verdict
    assert reason.startswith("tuned BDQN against NoisyNet: better on ")
    assert "\n" not in reason and "|" not in reason


def test_reason_words():
    assert rules.and_(["Acrobot"]) == "Acrobot"
    assert rules.and_(["a", "b", "c"]) == "a, b and c"
    assert rules.of(["A", "B", "C"], 3) == "all 3 envs"
    assert rules.of([], 3, notes=["A: x better"]) == "none of 3 envs (A: x better)"
    assert rules.of(["B"], 2, notes=["A: tie"]) == "1 of 2 envs (B; A: tie)"


def _builder():
    spec = importlib.util.spec_from_file_location(
        "build_reproduction", ROOT / "notebooks" / "build_reproduction.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_notebook_draws_every_figure_from_the_fixture(paper_root, deepsea_root):
    """Executes the notebook on the fixtures in a fresh kernel."""
    builder = _builder()
    stored = nbformat.read(ROOT / "notebooks" / "reproduction.ipynb", as_version=4)
    assert [c.source for c in stored.cells] == [
        c.source for c in builder.build().cells
    ], "notebook out of date: run python notebooks/build_reproduction.py"
    nb = builder.execute(
        builder.build(), ROOT / "notebooks", results=paper_root, deepsea=deepsea_root
    )
    code = [c for c in nb.cells if c.cell_type == "code"]
    text = "".join(o.get("text", "") for c in code for o in c.outputs)
    for name in [*figures.FIGURE_TITLES, "deepsea", "deepsea_posterior"]:
        assert f"DREW {name}" in text
    assert "8 finished (agent, size) cells" in text  # N = 10, 14 x 4 agents
    assert "| 10 | zero | adaptive | prior/N10-zero-adaptive | 2 |" in text
    assert "| ipblr | 10 | episode | draw/N10-ipblr-episode | 2 |" in text
    images = sum("image/png" in o.get("data", {}) for c in code for o in c.outputs)
    assert images == len(figures.FIGURE_TITLES) + 2
    assert os.environ.get("IPBLR_RESULTS") is None


# --------------------------------------------------------------------------- DeepSea


@pytest.fixture(scope="module")
def deepsea_root(tmp_path_factory) -> Path:
    """A copy of the committed DeepSea fixture: tuning, and N = 10, 14 (2 seeds)."""
    root = tmp_path_factory.mktemp("deepsea") / "deepsea"
    shutil.copytree(ROOT / "tests" / "fixtures" / "deepsea", root)
    return root


def test_deepsea_fixture_is_what_todays_commands_make(deepsea_root, capsys):
    for run in DEEPSEA_RUNS:
        words = [
            *run,
            f"root={deepsea_root}",
            *DEEPSEA_SCALE,
            *DEEPSEA_TINY,
            "dry_run=true",
        ]
        assert deepsea.main(words) == 0
        lines = capsys.readouterr().out.splitlines()
        assert lines and all(line.startswith("[finished]") for line in lines)


def test_deepsea_grid_follows_the_protocol(deepsea_root):
    sizes = deepsea_settings.resolved("sizes", deepsea_root)
    assert [c.name for c in sizes][:4] == [f"N10-{a}" for a in deepsea_settings.AGENTS]
    assert len(sizes) == len(deepsea_settings.SIZES) * len(deepsea_settings.AGENTS)
    for cell in sizes:
        size = int(cell.name[1:].split("-")[0])
        assert f"seeds={10 if size < 30 else 5}" in cell.words  # the CPU budget
        assert {
            "seed=10000",
            "episodes=10000",
            "solve_return=0.5",
            "buffer_size=10000",
            "env=DeepSea",
        } <= set(cell.words)
    # the tuned point: the lowest mean learning time, unsolved seeds at budget + 1
    out = deepsea_root / "tuning" / "N10-ipblr"
    arrays = np.load(out / "metrics.npz")
    summary = json.loads((out / "summary.json").read_text())
    scores = []
    for h in range(len(summary["points"])):
        times = []
        for s in range(2):
            r = arrays["episode_return"][h, s, : arrays["episode_count"][h, s]]
            bad = np.cumsum(r < 0.5) / np.arange(1, len(r) + 1)
            hit = np.flatnonzero(bad < 0.9)
            times.append(hit[0] + 1 if hit.size else 10001)
        scores.append(np.mean(times))
    sigma = summary["points"][int(np.argmin(scores))]["hparams"]["sigma"]
    assert f"sigma={sigma:g}" in sizes[0].words


def test_deepsea_prior_cells_swap_only_the_prior(deepsea_root):
    """Each prior cell is its beta rule's sizes cell with the other prior."""
    sizes = {c.name: c.words for c in deepsea_settings.resolved("sizes", deepsea_root)}
    prior = {c.name: c.words for c in deepsea_settings.resolved("prior", deepsea_root)}
    assert list(prior) == [
        f"N{n}-{s}"
        for n in (10, 14, 20)
        for s in ("informative-fixed", "zero-adaptive")
    ]
    for n in (10, 14, 20):
        for suffix, agent, now in (
            ("informative-fixed", "bdqn", "prior=informative"),
            ("zero-adaptive", "ipblr", "prior=zero"),
        ):
            words = set(prior[f"N{n}-{suffix}"])
            assert now in words
            assert words - {now} == set(sizes[f"N{n}-{agent}"])
            assert "seeds=10" in words and "seed=10000" in words


def test_deepsea_draw_cells_add_only_the_draw(deepsea_root):
    """Each draw cell is its agent's sizes cell with the draw held for an episode."""
    sizes = {c.name: c.words for c in deepsea_settings.resolved("sizes", deepsea_root)}
    draw = {c.name: c.words for c in deepsea_settings.resolved("draw", deepsea_root)}
    assert list(draw) == [
        f"N{n}-{a}-episode" for n in (10, 14, 20) for a in ("ipblr", "bdqn", "noisynet")
    ]
    for name, words in draw.items():
        assert set(words) - {"draw=episode"} == set(sizes[name.rsplit("-", 1)[0]])
        assert "draw=episode" in words and "seeds=10" in words


def test_draw_effect_pairs_each_held_draw_with_its_step_draw():
    solved = {"times": [3, 4, 5], "budget": 100}
    never = {"times": [None] * 3, "budget": 100}
    cells = {
        ("bdqn", "episode", 14): solved,
        ("bdqn", "step", 14): never,
        ("ipblr", "step", 10): solved,  # no held-draw partner: left out
        ("noisynet", "episode", 20): never,
        ("noisynet", "step", 20): never,
    }
    rows = deepsea_measures.draw_effect(cells)
    assert [(r["agent"], r["size"]) for r in rows] == [("bdqn", 14), ("noisynet", 20)]
    assert rows[0]["poi"] == 1.0 and rows[0]["outcome"] in ("better", "tie")
    assert rows[1]["outcome"] == deepsea_measures.NEITHER


def test_cap_step_is_the_first_refit_at_beta_max():
    cell = {
        "beta_max": 1e8,
        "curves": {
            "block_step": np.array([1000, 3000, 5000, 7000]),
            "beta": np.array([2e5, 9.9e7, 1e8, 1e8], np.float32),
        },
    }
    assert deepsea_measures.cap_step(cell) == 5000
    cell["curves"]["beta"] = np.array([2e5, 9.9e7, 5e7, 1e7], np.float32)
    assert deepsea_measures.cap_step(cell) is None
    no_head = {"beta_max": 1e8, "curves": {}}  # dqn, noisynet
    assert deepsea_measures.cap_step(no_head) is None


def test_two_cells_that_never_solve_are_no_evidence():
    never = {"times": [None] * 5, "budget": 100}
    once = {"times": [None] * 4 + [7], "budget": 100}
    outcome = deepsea_measures.sooner(never, dict(never))["outcome"]
    assert outcome == deepsea_measures.NEITHER
    assert deepsea_measures.sooner(once, never)["outcome"] in ("better", "tie")
    rows = [
        {"outcome": deepsea_measures.NEITHER},
        {"outcome": "better"},
        {"outcome": "tie"},
    ]
    verdict = deepsea_measures.tally("The prior", rows, "helps", "hurts")
    assert verdict.outcome == "helps" and verdict.numbers == tuple(rows)
    assert verdict.statement() == (
        "**The prior: helps (1 better, 0 worse, 1 tied, of 2 comparisons "
        "where a seed solved; in 1 more neither solves).**"
    )


def test_deepsea_large_cells_have_the_seeds_their_settings_give(deepsea_root, capsys):
    cells = {
        (f, c.name): c for f in deepsea.SUITE.figures for c in deepsea.SUITE.cells(f)
    }
    for size in (30, 40, 50):
        for agent in deepsea_settings.AGENTS:  # 5 seeds, the CPU budget
            sizes = cells[("sizes", f"N{size}-{agent}")]
            assert parts.seed_range(sizes) == (0, 5) and sizes.part_seeds is None
        control = cells[("control", f"N{size}-bootdqn")]  # 10, in parts of 5
        assert parts.seed_range(control) == (0, 10) and control.part_seeds == 5
    words = ["control", f"root={deepsea_root}", "cells=[N30-bootdqn]"]
    assert [r[1:] for r in planned(words, capsys)] == [
        ("N30-bootdqn-seeds0-4", 5, 0),
        ("N30-bootdqn-seeds5-9", 5, 5),
    ]


def test_deepsea_results_join_the_parts(deepsea_root, tmp_path):
    root = tmp_path / "deepsea"
    shutil.copytree(deepsea_root, root)
    alone = deepsea_measures.results(root)[("ipblr", 14)]
    cell = root / "sizes" / "N14-ipblr"
    shutil.copytree(cell, cell.with_name("N14-ipblr-seeds0-1"))
    shutil.move(cell, cell.with_name("N14-ipblr-seeds2-3"))
    merged = deepsea_measures.results(root)[("ipblr", 14)]
    assert merged["times"] == alone["times"] * 2
    assert merged["episodes"] == alone["episodes"] * 2
    assert merged["diagnostics"] == alone["diagnostics"]  # the same seeds twice
    table = "\n".join(deepsea_report.table({("ipblr", 14): merged}))
    assert "| ipblr | 14 | 4 |" in table


def test_deepsea_report_on_the_fixture(deepsea_root):
    assert deepsea.main(["report", f"root={deepsea_root}"]) == 0
    text = (deepsea_root / "REPORT.md").read_text()
    for agent in deepsea_settings.AGENTS:
        for size in (10, 14):
            assert f"| {agent} | {size} | 2 |" in text
    assert "Not finished yet: N20-ipblr" in text
    for name in ("deepsea.png", "deepsea_posterior.png"):
        assert (deepsea_root / name).stat().st_size > 1000
    for corner in (
        "| 10 | informative | adaptive | sizes/N10-ipblr | 2 |",
        "| 10 | zero | adaptive | prior/N10-zero-adaptive | 2 |",
        "| 10 | informative | fixed | prior/N10-informative-fixed | 2 |",
        "| 10 | zero | fixed | sizes/N10-bdqn | 2 |",
        "| 14 | zero | adaptive | prior/N14-zero-adaptive | not run yet |",
    ):
        assert corner in text
    assert "| fixed | 10 |" in text and "| adaptive | 10 |" in text
    assert "**The informative prior alone, the beta rule held:" in text
    for row in (
        "| ipblr | 10 | step | sizes/N10-ipblr | 2 |",
        "| ipblr | 10 | episode | draw/N10-ipblr-episode | 2 |",
        "| bdqn | 10 | episode | draw/N10-bdqn-episode | 2 |",
        "| bdqn | 14 | episode | draw/N14-bdqn-episode | not run yet |",
    ):
        assert row in text
    assert re.search(
        r"\| noisynet \| 10 \| episode \| draw/N10-noisynet-episode \| 2 \| "
        r"\d/2 \| [^|]+ \| - \| - \|",
        text,
    )
    for agent in ("ipblr", "bdqn", "noisynet"):
        assert f"- **{agent}, the draw held for an episode: " in text
    assert (
        "- **The largest size that any paper agent solves on at least half its" in text
    )
    assert "## The positive control: bootdqn, with the mapping per seed" in text
    assert "## The BLR head made to explore deeply" in text
    summary = text.split("## Summary\n", 1)[1].split("## Tuning", 1)[0]
    assert summary.lstrip().startswith("- **The largest size that any paper agent")
    assert "- **The positive control, bootdqn (run at N = 10, 14): " in summary
    assert "- The deep-exploration options have not run yet." in summary
    assert "The pilot has not finished: the deep figure cannot run yet." in text
    assert "| ipblr | + both | 30 | not run yet |" in text
    assert "- The deep-exploration options have not run yet." in text
    for row in ("| bootdqn | 10 | 2 |", "| bootdqn | 14 | 2 |", "| ipblr | 14 | 2 |"):
        assert row in text.split("## The positive control")[1]
    assert "- **The positive control, bootdqn (run at N = 10, 14): " in text
    assert "| bootdqn | prior_scale=1: " in text  # its tuning row
    for what in ("ipblr's adaptive beta", "The adaptive beta with the zero prior"):
        assert (
            f"- {what} (median over seeds) reaches its cap beta_max = 1e+08: " in text
        )


def test_deepsea_control_cells_are_the_sizes_cells_with_the_mapping_per_seed(
    deepsea_root,
):
    tuning = {
        c.name: set(c.words) for c in deepsea_settings.resolved("tuning", deepsea_root)
    }
    per_seed = ("bootdqn", "su")  # the control and the agents judged against it
    assert list(tuning) == [f"N10-{a}" for a in (*deepsea_settings.AGENTS, *per_seed)]
    bootdqn = tuning["N10-bootdqn"]
    assert {"prior_scale=[1,3,5,10]", "mapping=seed", "agent=bootdqn"} <= bootdqn
    su = {"noise_variance=[1,5]", "policy_scale=[0.01,1]", "mapping=seed", "agent=su"}
    assert su <= tuning["N10-su"]
    for name, words in tuning.items():
        if name.removeprefix("N10-") not in per_seed:
            assert "mapping=shared" in words
    control = deepsea_settings.resolved("control", deepsea_root)
    control = {c.name: c.words for c in control}
    sizes = {c.name: c.words for c in deepsea_settings.resolved("sizes", deepsea_root)}
    expected = [f"N{n}-bootdqn" for n in (10, 14, 20, 30, 40, 50)]
    expected += [f"N{n}-su" for n in (10, 14, 20, 30, 40, 50, 100)]  # its authors' 100
    expected += [f"N{n}-{a}" for n in (10, 14, 20) for a in ("dqn", "ipblr")]
    expected += ["N20-su-posterior", "N10-su-sgd4", "N20-su-sgd2", "N30-su-sgd2"]
    assert list(control) == expected
    assert "mean=posterior" in control["N20-su-posterior"]
    assert "sgd_steps=4" in control["N10-su-sgd4"]
    assert "sgd_steps=2" in control["N20-su-sgd2"]
    assert "sgd_steps=2" in control["N30-su-sgd2"]
    # the report's protocol row names each schedule cell with its Adam steps
    assert deepsea_control.SCHEDULE_CELLS.split("; ") == [
        "su-sgd4 at N = 10: 4 a step, 40 an episode",
        "su-sgd2 at N = 20: 2 a step, 40 an episode",
        "su-sgd2 at N = 30: 2 a step, 60 an episode",
    ]
    for name, words in control.items():
        assert "mapping=seed" in words and "seed=10000" in words
        # bootdqn's and su's at N >= 30 in parts of 5; su's N = 100, 5 seeds
        assert ("seeds=5" if name == "N100-su" else "seeds=10") in words
        if "-dqn" in name or "-ipblr" in name:  # the paper agents' cells, remapped
            remapped = set(words) - {"mapping=seed"}
            assert remapped == set(sizes[name]) - {"mapping=shared"}
    # the tuned prior_scale: the fixture's lowest mean learning time
    best = deepsea_settings.tuned(deepsea_root, "bootdqn")
    assert set(best) == {"prior_scale"}
    assert f"prior_scale={best['prior_scale']:g}" in control["N10-bootdqn"]


def planned(words: list[str], capsys) -> list[tuple[str, str, int, int]]:
    """(state, folder name, seeds, first_seed) of each run a dry run lists."""
    assert deepsea.main([*words, "dry_run=true"]) == 0
    out = []
    for line in capsys.readouterr().out.splitlines():
        found = dict(w.split("=", 1) for w in line.split()[4:])
        state = line.split("]")[0].strip("[")
        name = found["out"].rsplit("/", 1)[-1]
        out.append((state, name, int(found["seeds"]), int(found.get("first_seed", 0))))
    return out


def test_parts_split_a_cell_into_runs_of_consecutive_seeds(deepsea_root, capsys):
    words = ["control", f"root={deepsea_root}", "cells=[N50-bootdqn]"]
    runs = planned([*words, "part_seeds=3"], capsys)
    assert all(r[0] == "new" for r in runs)
    # seeds 0-9 of the cell, in order, the last part shorter
    assert [r[1:] for r in runs] == [
        ("N50-bootdqn-seeds0-2", 3, 0),
        ("N50-bootdqn-seeds3-5", 3, 3),
        ("N50-bootdqn-seeds6-8", 3, 6),
        ("N50-bootdqn-seeds9-9", 1, 9),
    ]
    # part=I runs one of them: one job of an array
    assert planned([*words, "part_seeds=3", "part=2"], capsys) == [runs[1]]
    # a cell whose seeds fit one run is the cell itself
    assert planned([*words, "part_seeds=10"], capsys) == [("new", "N50-bootdqn", 10, 0)]
    # a finished cell stays itself whatever part_seeds asks
    tiny = [*DEEPSEA_SCALE, *DEEPSEA_TINY]  # the fixture's scale
    done = planned(
        ["control", f"root={deepsea_root}", "cells=[N10-dqn]", "part_seeds=1", *tiny],
        capsys,
    )
    assert done == [("finished", "N10-dqn", 2, 0)]


@pytest.mark.parametrize(
    "word, message",
    [
        ("part_seeds=0", "part_seeds=0: it is at least 1"),
        ("part=0", "part=0: the parts are counted from 1"),
        ("part=3", "part=3: control/N50-bootdqn runs as 2 part(s)"),
    ],
)
def test_bad_parts_are_one_line_and_exit_2(word, message, deepsea_root, capsys):
    words = ["control", f"root={deepsea_root}", "cells=[N50-bootdqn]", word]
    assert deepsea.main([*words, "dry_run=true"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def runs_of(root: Path, cell: str, part_seeds: int | None = None) -> list[str]:
    """The folder names of the runs that make up one control cell."""
    options = suite.Options(cells=(cell,), part_seeds=part_seeds)
    chosen = suite.chosen_cells(deepsea.SUITE, "control", options, {}, [])
    return [c.name for c in suite.chosen_runs(chosen, options, root)]


def test_a_cell_run_in_parts_reads_as_the_cell_once_all_have_finished(
    deepsea_root, tmp_path
):
    root = tmp_path / "deepsea"
    shutil.copytree(deepsea_root, root)
    cell = root / "control" / "N14-ipblr"
    alone = deepsea_measures.read_cell(cell)
    first = cell.with_name("N14-ipblr-seeds0-4")
    second = cell.with_name("N14-ipblr-seeds5-9")
    shutil.copytree(cell, first)
    shutil.move(cell, second)
    (second / "summary.json").rename(second / "summary.json.away")
    assert parts.seed_folders(cell) == [first]  # the seeds part 1 holds
    (static,) = [c for c in deepsea.SUITE.cells("control") if c.name == "N14-ipblr"]
    assert parts.state(static, root) == "partial"
    # the figure command goes on with the parts the cell was begun in
    assert runs_of(root, "N14-ipblr") == [first.name, second.name]
    assert runs_of(root, "N14-ipblr", part_seeds=2) == [first.name, second.name]
    (second / "summary.json.away").rename(second / "summary.json")
    assert parts.seed_folders(cell) == [first, second]
    assert parts.state(static, root) == "done"
    merged = deepsea_measures.read_cell(cell)
    assert merged["times"] == alone["times"] * 2  # the same 2 seeds in each part
    assert merged["episodes"] == alone["episodes"] * 2
    assert merged["wall_s"] == pytest.approx(2 * alone["wall_s"])
    # a longer finished part is read before shorter ones at the same seed
    shutil.copytree(second, cell.with_name("N14-ipblr-seeds0-9"))
    assert parts.seed_folders(cell) == [cell.with_name("N14-ipblr-seeds0-9")]
    # a cell's own finished folder is read before any parts
    shutil.copytree(second, cell)
    assert parts.seed_folders(cell) == [cell]
    assert runs_of(root, "N14-ipblr", part_seeds=2) == ["N14-ipblr"]


def cell_of(times, budget=10_000):
    return {"times": list(times), "budget": budget}


def test_control_growth_fits_a_power_and_an_exponential():
    power = {("bootdqn", n): cell_of([3 * n**2] * 4) for n in (10, 14, 20, 30)}
    fit = deepsea_control.growth(power)
    assert fit["sizes"] == [10, 14, 20, 30]
    assert fit["polynomial"]["slope"] == pytest.approx(2.0, rel=1e-9)
    assert fit["polynomial"]["rss"] < 1e-12 < fit["exponential"]["rss"]
    expo = {("bootdqn", n): cell_of([5 * 1.2**n] * 3) for n in (10, 14, 20)}
    fit = deepsea_control.growth(expo)
    assert np.exp(fit["exponential"]["slope"]) == pytest.approx(1.2, rel=1e-9)
    assert fit["exponential"]["rss"] < 1e-12 < fit["polynomial"]["rss"]
    # a size that half its seeds did not solve is left out; 2 sizes fit nothing
    few = {**expo, ("bootdqn", 20): cell_of([None, None, 40])}
    assert deepsea_control.growth(few) is None


def test_control_verdict_says_whether_the_harness_can_be_passed():
    found = {("ipblr", 10): cell_of([50, 60]), ("ipblr", 14): cell_of([None, None])}
    passing = {
        ("bootdqn", 10): cell_of([30, 40]),
        ("bootdqn", 20): cell_of([200, None]),
        ("dqn", 10): cell_of([None, 90]),
    }
    text = "\n".join(deepsea_control.control_lines(passing, found))
    assert "the largest size it solves on at least half its seeds is N = 20" in text
    assert "of any paper agent, N = 10" in text
    assert "The harness can be passed" in text
    assert "fewer than 3 sizes" in text
    failing = {("bootdqn", 10): cell_of([30, 40]), ("bootdqn", 14): cell_of([None] * 2)}
    text = "\n".join(deepsea_control.control_lines(failing, found))
    assert "not been shown passable" in text
    assert "| 10 | dqn | " in "\n".join(deepsea_control.control_lines(passing, found))
    assert deepsea_control.control_lines({}, found)[-1].endswith("not run yet.")


def test_the_deep_goal_needs_half_the_seeds_and_twice_the_controls_time():
    control = {
        ("bootdqn", 10): cell_of([100, 100]),
        ("bootdqn", 14): cell_of([200, 200]),
        ("bootdqn", 20): cell_of([None, None]),  # unsolved by the control: not read
    }
    met = {**control, ("su", 10): cell_of([150, 250]), ("su", 14): cell_of([400, 1])}
    verdict = deepsea_control.deep_goal(met, "su")
    assert verdict.outcome == "holds" and [r["size"] for r in verdict.numbers] == [
        10,
        14,
    ]
    slow = {**met, ("su", 14): cell_of([450, 350])}  # median 400: 2.0x, still met
    assert deepsea_control.deep_goal(slow, "su").outcome == "holds"
    slower = {**met, ("su", 14): cell_of([451, 451])}
    verdict = deepsea_control.deep_goal(slower, "su")
    assert verdict.outcome == "partly"
    assert verdict.reason.endswith("N = 14: median learning time 2.25x bootdqn's")
    unsolved = {**met, ("su", 10): cell_of([None, None, 5])}
    verdict = deepsea_control.deep_goal(unsolved, "su")
    assert "first missed at N = 10: solved on fewer than half" in verdict.reason
    assert deepsea_control.deep_goal(control, "su").outcome == "pending"
    timed = {key: {**cell, "wall_s": 120} for key, cell in met.items()}
    lines = deepsea_control.deep_agent_lines(timed)
    assert lines[0].startswith("- **su explores as deeply as the control: holds")
    assert "N = 10: 2 min against 2" in lines[2]
    # su's size past bsuite's has no control beside it: its own line
    far = {**timed, ("su", 100): {**cell_of([None, 900, None], 5000), "wall_s": 600}}
    lines = deepsea_control.deep_agent_lines(far)
    assert lines[3] == (
        "  Past bsuite's sizes, at N = 100: 1/3 seeds solved, "
        "median learning time > 5000 episodes, 10 min."
    )


def test_deepsea_reach_is_the_largest_size_half_the_seeds_solve():
    found = {
        ("ipblr", 10): {"times": [500, None]},  # half solved: counts
        ("ipblr", 14): {"times": [None, None]},
        ("ipblr", 20): {"times": [None, 900, 800]},  # not contiguous, still the largest
        ("bdqn", 10): {"times": [None, None, 700]},  # a third: does not count
    }
    assert deepsea_measures.reach(found, "ipblr") == 20
    assert deepsea_measures.reach(found, "bdqn") is None
    assert deepsea_measures.reach_text(found, "ipblr").endswith("seeds is N = 20")
    assert deepsea_measures.reach_text(found, "bdqn") == (
        "no size is solved by at least half its seeds"
    )


def test_deepsea_report_names_the_machine_of_each_cell_where_recorded():
    record = {"cpu": "Xeon @ 2.00GHz", "cpu_count": 2, "backend": "cpu"}
    assert deepsea_measures.machine_text(record) == "Xeon @ 2.00GHz (2 CPUs)"
    gpu = {**record, "backend": "gpu", "devices": 1, "device_kind": "NVIDIA H100"}
    assert deepsea_measures.machine_text(gpu) == "1 x NVIDIA H100 (gpu)"
    assert deepsea_measures.machine_text(None) is None
    old = {("ipblr", 10): {"machines": [None]}, ("dqn", 50): {"machines": [None]}}
    assert deepsea_report.machine_note(old) == []  # nothing recorded: no line
    found = {**old, ("dqn", 50): {"machines": ["Xeon @ 2.00GHz (2 CPUs)"]}}
    (line,) = [text for text in deepsea_report.machine_note(found) if text]
    assert "N50-dqn on Xeon @ 2.00GHz (2 CPUs)" in line
    assert "N10-ipblr" not in line and line.endswith("predate the machine record.")


@pytest.mark.parametrize(
    "words, message",
    [
        (["sizes", "envs=[CartPole]"], "envs does not apply to DeepSea"),
        (["tuning", "cells=[N99-*]"], "no cell of tuning matches N99-*"),
        (["report", "seeds=3"], "report takes only root="),
    ],
)
def test_deepsea_bad_input(words, message, tmp_path, capsys):
    root = [] if words[0] == "report" else [f"root={tmp_path}"]
    assert deepsea.main([*words, *root]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_a_paper_cell_run_in_parts_loads_as_the_cell(paper_root, tmp_path):
    root = tmp_path / "paper"
    shutil.copytree(paper_root, root)
    series = paper_series.Series("ipblr", "CartPole", "fig2", "CartPole-ipblr")
    alone = paper_series.load(root, series)
    cell = root / "fig2" / "CartPole-ipblr"
    shutil.copytree(cell, cell.with_name("CartPole-ipblr-seeds0-1"))
    shutil.move(cell, cell.with_name("CartPole-ipblr-seeds2-3"))
    merged = paper_series.load(root, series)
    assert (alone.seeds, merged.seeds) == (2, 4)
    np.testing.assert_array_equal(merged.returns[:2], alone.returns)
    np.testing.assert_array_equal(merged.returns[2:], alone.returns)
    assert merged.wall_s == pytest.approx(2 * alone.wall_s)
    capped = paper_series.load(root, dataclasses.replace(series, seeds=3))
    assert capped.seeds == 3
    (row,) = [
        r for r in tables.wall_times(root) if r.startswith("| fig2 | CartPole-ipblr |")
    ]
    assert row.split(" | ")[2:4] == ["4", "2"]  # 4 seeds in 2 runs
    shutil.rmtree(cell.with_name("CartPole-ipblr-seeds0-1"))
    assert paper_series.load(root, series) is None  # no folder holds seed 0


def test_more_seeds_are_the_settings_own(paper_root, tmp_path, capsys):
    """The cells given more seeds are listed by hand in the settings, in parts of
    the protocol's count, and the figure command runs their parts."""
    cells = {(f, c.name): c for f in settings.ALL_FIGURES for c in settings.cells(f)}
    for key, seeds in settings.MORE_SEEDS.items():
        assert parts.seed_range(cells[key]) == (0, seeds)
        assert cells[key].part_seeds == seeds // 2
    assert cells[("fig2", "CartPole-dqn")].part_seeds is None
    assert parts.seed_range(cells[("fig3", "CartPole-ipblr-D2-tanh")]) == (0, 5)
    root = tmp_path / "paper"
    shutil.copytree(paper_root, root)
    shutil.rmtree(root / "fig2" / "CartPole-ipblr")  # the fixture's has 2 seeds
    words = ["fig2", f"root={root}", "cells=[CartPole-ipblr]", "dry_run=true"]
    assert paper.main([*words, *TINY]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.rsplit("/", 1)[1] for line in lines] == [
        "CartPole-ipblr-seeds0-9",
        "CartPole-ipblr-seeds10-19",
    ]


# Figures whose cells are still being run and committed part by part (a figure's runs
# go on where they stopped): on the committed results their cells may be to run or
# partial. Once every cell of one is done, the test below asks for its name to go.
RUNNING = {"authors"}


def test_the_lists_are_the_settings_cells_whatever_the_results(tmp_path, capsys):
    """``--list`` prints every cell, from the settings alone: in a folder with no
    results each is to run, and on the committed results each is done (a figure of
    :data:`RUNNING`: at least one is not yet)."""

    def columns(line):  # name, state, seeds[, reads]
        return re.split(r"\s{2,}", line.strip())

    for program, suite_ in ((paper, paper.SUITE), (deepsea, deepsea.SUITE)):
        every = [f"{f}/{c.name}" for f in suite_.figures for c in suite_.cells(f)]
        assert program.main(["--list", f"root={tmp_path / 'none'}"]) == 0
        empty = [columns(line) for line in capsys.readouterr().out.splitlines()]
        assert [row[0] for row in empty] == every
        assert {row[1] for row in empty} == {"to run"}
        assert program.main(["--list", f"root={ROOT / suite_.root}"]) == 0
        done = [columns(line) for line in capsys.readouterr().out.splitlines()]
        assert [row[0] for row in done] == every
        finished = {row[1] for row in done if row[0].split("/")[0] not in RUNNING}
        assert finished == {"done"}
        for figure in RUNNING & set(suite_.figures):
            states = {row[1] for row in done if row[0].split("/")[0] == figure}
            assert states != {"done"}, f"{figure} is done: take it out of RUNNING"
    (row,) = [row for row in empty if row[0] == "control/N50-bootdqn"]
    assert row[2:] == ["seeds 0-9 in parts of 5", "reads tuning/N10-bootdqn"]


@pytest.mark.parametrize(
    "marker, report, heading",
    [
        ("verdicts", "results/paper/REPORT.md", "## Verdicts"),
        ("deepsea", "results/deepsea/REPORT.md", "## Summary"),
    ],
)
def test_readme_verdicts_are_the_reports(marker, report, heading):
    """The README's copies (``python -m experiments.tools.readme``) are the committed
    reports' verdict (paper) and summary (DeepSea) sections, word for word."""
    text = (ROOT / report).read_text().split(f"\n{heading}\n", 1)[1]
    text = text.split("\n## ", 1)[0].strip()
    readme = (ROOT / "README.md").read_text()
    copied = readme.split(f"<!-- {marker}: copied from {report} -->\n", 1)[1]
    assert copied.split(f"\n<!-- /{marker} -->", 1)[0].strip() == text


def test_deepsea_tuning_picks_the_lowest_mean_learning_time(tmp_path, monkeypatch):
    """The fixture's tiny seeds never solve (all tie), so the pick is pinned here on
    hand-made learning times: unsolved seeds count as the budget + 1."""
    out = tmp_path / "tuning" / "N10-ipblr"
    out.mkdir(parents=True)
    (out / "config.json").write_text(json.dumps({"runs": [{"static": {}}]}))
    points = [  # means: 5001 (one unsolved: 10001), 3000, 3500
        {"run": 0, "hparams": {"sigma": 0.3}, "learning_times": [1, None]},
        {"run": 0, "hparams": {"sigma": 1.0}, "learning_times": [2000, 4000]},
        {"run": 0, "hparams": {"sigma": 3.0}, "learning_times": [3000, 4000]},
    ]
    monkeypatch.setattr(deepsea_settings, "seed_learning_times", lambda _: points)
    assert deepsea_settings.tuned(tmp_path, "ipblr", episodes=10000) == {"sigma": 1.0}


def test_figure3s_fig2_series_follows_its_envs_seed_count(paper_root, tmp_path):
    """The 256/tanh series (Figure 2's ipblr run) takes as many seeds as the other
    Figure 3 cells hold: the fixture's 2, and 4 once they hold 4."""
    root = tmp_path / "paper"
    shutil.copytree(paper_root, root)

    def reused():
        (s,) = [
            s
            for s in paper_series.series_of(root)["fig3"]
            if s.env == "CartPole" and s.figure == "fig2"
        ]
        return s.seeds

    assert reused() == 2
    cell = root / "fig3" / "CartPole-ipblr-D2-tanh"
    shutil.copytree(cell, cell.with_name(cell.name + "-seeds0-1"))
    shutil.move(cell, cell.with_name(cell.name + "-seeds2-3"))
    assert reused() == 4


def test_wall_times_are_per_cell(paper_root):
    rows = tables.wall_times(paper_root)
    cells = [(f, c.name) for f in settings.ALL_FIGURES for c in settings.cells(f)]
    assert len(rows) == 2 + len(cells)
    (row,) = [r for r in rows if r.startswith("| fig2 | CartPole-ipblr |")]
    assert row.split(" | ")[2:4] == ["2", "1"]
    (row,) = [r for r in rows if r.startswith("| fig2 | Acrobot-ipblr |")]
    assert row.endswith("| not finished | | | |")


def test_the_studys_tuned_table_is_the_tuning_folders_choices():
    """experiments/paper/settings.py's TUNED is what results/paper/tuning chose
    (bootdqn's and su's: results/paper/<agent>-tuning, where it has run), over the
    keys of its grid."""
    from experiments.paper import extra
    from ipblr_jax import envs

    root = ROOT / "results" / "paper"
    table = {}
    for env in settings.ENVS:
        chosen = {
            agent: settings.tuned(root, env, agent) for agent in suite.PAPER_AGENTS
        }
        for agent in extra.AGENTS:
            figure = extra.tuning_figure(agent)
            if (root / figure / f"{env}-{agent}").is_dir():
                chosen[agent] = settings.tuned(root, env, agent, figure)
        table[envs.resolve_env_id(env)] = chosen
    assert table == settings.TUNED
    for chosen in settings.TUNED.values():
        for agent, values in chosen.items():
            assert tuple(values) == settings.TUNED_KEYS[agent], agent


def test_every_study_tunes_over_the_same_grid():
    """Equal tuning effort: the DeepSea study's grid is the paper study's, each kept in
    its own settings (a study reads no other study)."""
    assert deepsea_settings.TUNING_GRID == settings.TUNING_GRID
    assert deepsea_settings.TUNED_KEYS == settings.TUNED_KEYS
    agents = (*deepsea_settings.AGENTS, deepsea_settings.CONTROL)
    assert set(settings.TUNING_GRID) == {*agents, *deepsea_settings.DEEP_AGENTS}


def test_the_study_commands_pass_their_tuned_values():
    """The generic command applies no tuned value, so every cell that runs at its
    agent's tuned values names them in its own words once resolved: on the fixture's
    tuning folders, each tuned key of the cell's agent is one of its words."""
    cells = [
        cell
        for figure in settings.ALL_FIGURES
        for cell in settings.cells(figure)
        if cell.tuned is not None
    ]
    assert cells
    for cell in cells:
        agent = suite.cell_agent(cell)
        words = {w.partition("=")[0] for w in cell.words}
        tuned = set(settings.TUNED_KEYS[agent]) - words  # read when it runs
        resolved = cell.resolved(ROOT / "results" / "paper")
        names = {w.partition("=")[0] for w in resolved.words}
        assert tuned <= names, (cell.figure, cell.name, tuned - names)
