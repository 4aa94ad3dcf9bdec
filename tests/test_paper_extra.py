"""The reproduction's figures outside the paper's claims (``experiments.paper.extra``):
bootdqn's tuning and cells, ipblr's DeepSea option, and their report section, on the
committed tiny CartPole fixture."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import paper
from experiments.deepsea import deep, deep_report
from experiments.figures import parts
from experiments.paper import extra, extra_report, measures, settings, tables
from experiments.paper import report as paper_report
from experiments.paper import series as paper_series

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "paper"
sys.path.insert(0, str(ROOT / "tests"))
from make_paper_fixture import SCALE, TINY  # noqa: E402


@pytest.fixture
def root(tmp_path) -> Path:
    """A copy of the paper fixture."""
    out = tmp_path / "paper"
    shutil.copytree(FIXTURE, out)
    return out


def test_the_fixture_is_what_todays_commands_make(root, capsys):
    for words in [(f,) for f in extra.FIGURES]:
        code = paper.main([*words, f"root={root}", *SCALE, *TINY, "dry_run=true"])
        out = capsys.readouterr().out
        assert code == 0
        lines = out.splitlines()
        assert lines and all(line.startswith("[finished]") for line in lines), out


def winner(root: Path) -> float:
    """bootdqn's tuned prior_scale, read independently of settings.tuned."""
    out = root / "bootdqn-tuning" / "CartPole-bootdqn"
    summary = json.loads((out / "summary.json").read_text())
    means = [p["final_return"]["mean"] for p in summary["points"]]
    return summary["points"][int(np.argmax(means))]["hparams"]["prior_scale"]


def test_the_cells_follow_the_protocol(root):
    words = {}  # figure -> cell -> its words
    for figure in extra.FIGURES:
        cells = settings.resolved(figure, root, ["CartPole"])
        words[figure] = {c.name: set(c.words) for c in cells}
    assert list(words["bootdqn-tuning"]) == ["CartPole-bootdqn"]
    assert {
        "agent=bootdqn",
        "prior_scale=[1,3,5,10]",
        "seeds=3",
        "seed=0",
        "episodes=300",
    } <= words["bootdqn-tuning"]["CartPole-bootdqn"]
    cell = words["bootdqn"]["CartPole-bootdqn"]
    assert {f"prior_scale={winner(root):g}", "seeds=10", "seed=10000"} <= cell
    assert "episodes=1000" in cell
    assert {
        "agent=su",
        "noise_variance=[1,5]",
        "policy_scale=[0.01,1]",
        "seeds=3",
        "seed=0",
        "episodes=300",
    } <= words["su-tuning"]["CartPole-su"]
    summary = json.loads(
        (root / "su-tuning" / "CartPole-su" / "summary.json").read_text()
    )
    best = max(summary["points"], key=lambda p: p["final_return"]["mean"])
    su_values = {
        f"{k}={best['hparams'][k]:g}" for k in ("noise_variance", "policy_scale")
    }
    assert (
        su_values | {"seeds=10", "seed=10000", "episodes=1000"}
        <= words["su"]["CartPole-su"]
    )
    fig2 = settings.resolved("fig2", root, ["CartPole"])
    # Figure 2's ipblr at the deep cells' 10 seeds (the settings give it 20)
    ipblr = {c.name: set(c.words) - {"seeds=20"} | {"seeds=10"} for c in fig2}
    deep_cell = words["deep"]["CartPole-ipblr-targets"]
    # Figure 2's ipblr cell, plus the option's keys and nothing else
    assert deep_cell - ipblr["CartPole-ipblr"] == {"draw=episode", "targets=draw"}
    assert ipblr["CartPole-ipblr"] - deep_cell == set()
    held = words["deep"]["CartPole-ipblr-episode"]  # the held draw alone
    assert held - ipblr["CartPole-ipblr"] == {"draw=episode"}
    assert ipblr["CartPole-ipblr"] - held == set()
    assert list(words["deep"]) == ["CartPole-ipblr-targets", "CartPole-ipblr-episode"]
    every = [
        c.out(root)
        for f in settings.ALL_FIGURES
        for c in settings.resolved(f, root, ["CartPole"])
    ]
    assert len(every) == len(set(every))
    assert len(settings.resolved("bootdqn-tuning", root)) == 3  # every env


def test_the_variant_is_the_deepsea_studys_choice():
    """The option series the paper study states is the one the DeepSea study's rule
    picks from its committed folders, with the run keys that rule gives it."""
    sea = ROOT / "results" / "deepsea"
    assert deep.best_variant(sea) == extra.VARIANT
    words = {**deep.HELD, **deep.variant_values(sea, "ipblr", extra.VARIANT)}
    assert words == extra.VARIANT_WORDS
    assert extra.VARIANT_NAME == f"ipblr {deep_report.NAMES[extra.VARIANT]}"
    assert (ROOT / "results" / "paper" / extra.DEEPSEA_REPORT).resolve().is_file()


def test_without_its_inputs_a_figure_is_one_line_and_exit_2(tmp_path, capsys):
    empty = tmp_path / "paper"
    empty.mkdir()
    for figure, needs in (("bootdqn", "bootdqn-tuning"), ("deep", "tuning")):
        assert paper.main([figure, f"root={empty}", "dry_run=true"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needs in err, err


def test_bootdqn_cells_run_in_parts_of_5_seeds(root, capsys):
    (cell,) = settings.cells("bootdqn", ["CartPole"])
    assert parts.seed_range(cell) == (0, extra.SEEDS)
    assert cell.part_seeds == extra.PART_SEEDS["bootdqn"]
    # the fixture's cell: 4 seeds, run in parts of 2
    scale = [w for w in SCALE if not w.startswith("seeds=")]
    words = [f"root={root}", *scale, "seeds=4", *TINY, "dry_run=true"]
    assert paper.main(["bootdqn", *words]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("]")[0] for line in lines] == ["[finished", "[finished"]
    assert lines[1].endswith("bootdqn/CartPole-bootdqn-seeds2-3")
    assert "first_seed=2" in lines[1] and "seeds=2" in lines[1]
    shutil.rmtree(root / "bootdqn" / "CartPole-bootdqn-seeds2-3")
    assert paper.main(["bootdqn", *words]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("]")[0] for line in lines] == ["[finished", "[new"]
    assert lines[1].endswith("bootdqn/CartPole-bootdqn-seeds2-3")


def test_the_report_section(root, monkeypatch):
    monkeypatch.setattr(measures, "REPS", 100)
    all_series, data = paper_series.load_all(root)
    names = [(s.env, s.name, s.figure) for s in all_series["extra"]]
    assert names == [
        ("CartPole", "bootdqn", "bootdqn"),
        ("CartPole", "su", "su"),
        ("CartPole", "ipblr + draw targets", "deep"),
        ("CartPole", "ipblr, draw held for an episode", "deep"),
    ]
    boot = data["CartPole/bootdqn"]
    assert boot.seeds == 4  # the cell's two parts of 2 seeds
    text = paper_report.build_report(root)
    section = text[text.index("## Outside the claims") :]
    assert "Chosen: `ipblr + draw targets` ([the DeepSea report](" in section
    assert f"prior_scale={winner(root):g} |" in section
    for row in (
        "| CartPole | bootdqn | 4 |",
        "| CartPole | su | 2 |",
        "| CartPole | ipblr + draw targets | 2 |",
    ):
        assert row in section
    x = "CartPole/ipblr + draw targets"
    y = "CartPole/ipblr"
    held = "CartPole/ipblr, draw held for an episode"
    compared = [
        line.split(" | ")[:3]
        for line in section.splitlines()
        if line.startswith("| CartPole/")
    ]
    pairs = [
        ("CartPole/bootdqn", y),
        ("CartPole/bootdqn", "CartPole/dqn"),
        ("CartPole/su", y),
        ("CartPole/su", "CartPole/bootdqn"),
        (x, y),
        (held, y),
        (x, held),
    ]
    expected = []
    for measure in ("final_return", "auc"):
        expected += [[f"| {a}", b, measure] for a, b in pairs]
    assert compared == expected
    # the cost line, against the two runs' own numbers
    mine = data[x].measure("final_return").mean()
    ci = extra_report.interval(data[y].measure("final_return"), reps=100)["ci95"]
    if ci[0] <= mine <= ci[1]:
        expected = "CI of Figure 2's ipblr on 1 of 1 envs run (CartPole)"
    else:
        side = "below" if mine < ci[0] else "above"
        expected = f"CI of Figure 2's ipblr on 0 of 1 envs run; {side} it on CartPole"
    assert (
        f"`ipblr + draw targets`'s mean final_return lies inside the 95% {expected}"
        in section
    )
    assert "Beside it, `ipblr, draw held for an episode`'s mean" in section
    assert "**su beside Figure 2's ipblr:** `su`'s mean final_return" in section
    su_tuned = settings.tuned(root, "CartPole", "su", "su-tuning")
    assert tables.values_text(su_tuned) + " |" in section
    # Figure 2's table lists them below the paper's series
    claim_a = text[text.index("## (a)") : text.index("## (b)")]
    assert "| CartPole | ipblr + draw targets |" in claim_a


def test_the_section_waits_for_its_runs(tmp_path):
    root = tmp_path / "paper"
    shutil.copytree(FIXTURE, root)
    for figure in extra.FIGURES:
        shutil.rmtree(root / figure)
    all_series, data = paper_series.load_all(root)
    assert not any(paper_series.key(s) in data for s in all_series["extra"])
    lines = extra_report.section(root, data, all_series["fig2"], all_series["extra"])
    text = "\n".join(lines)
    assert "| CartPole | not run | |" in text
    assert "No run of this section has finished yet." in text


def test_wall_times_list_the_cells_outside_the_claims(root):
    rows = {tuple(r.split(" | ")[:2]): r for r in tables.wall_times(root)}
    # the fixture's CartPole bootdqn cell is two parts; the other envs' cells are
    # not there
    boot = rows[("| bootdqn", "CartPole-bootdqn")].split(" | ")
    assert boot[2:4] == ["4", "2"]
    assert rows[("| bootdqn", "Acrobot-bootdqn")].endswith("not finished | | | |")
    assert rows[("| deep", "CartPole-ipblr-targets")].split(" | ")[2:4] == ["2", "1"]
