"""A finished run folder is checked whole before it is used: the run command, the
report and the figure command each refuse a folder with one file cut short or
deleted, in one line naming the file, and leave every folder as it was."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from experiments import report as report_cli
from experiments.command import folder
from experiments.command import run as run_cli
from experiments.deepsea import main as deepsea_main

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "deepsea"
CELL = Path("tuning") / "N10-dqn"
DAMAGES = [
    (name, how)
    for name in (folder.CONFIG, folder.SUMMARY, folder.METRICS)
    for how in ("cut", "deleted")
]


def files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()
    }


def damage(path: Path, how: str) -> None:
    if how == "cut":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        path.unlink()


@pytest.fixture
def damaged(request, tmp_path):
    """A copy of the DeepSea fixture with one file of ``CELL`` damaged: the root, the
    damaged file, the cell's run words and every file before the command."""
    name, how = request.param
    root = tmp_path / "deepsea"
    shutil.copytree(FIXTURE, root)
    out = root / CELL
    words = json.loads((out / folder.CONFIG).read_text())["command"][3:]
    words = [w for w in words if not w.startswith("out=")] + [f"out={out}"]
    damage(out / name, how)
    return root, out / name, words, files(root)


def refused(capsys, code: int, path: Path) -> None:
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert str(path) in err and "Traceback" not in err


@pytest.mark.parametrize("damaged", DAMAGES, indirect=True, ids=str)
def test_the_run_command_refuses_a_damaged_folder(damaged, capsys):
    root, path, words, before = damaged
    refused(capsys, run_cli.main(words), path)
    assert files(root) == before


@pytest.mark.parametrize("damaged", DAMAGES, indirect=True, ids=str)
def test_the_reports_refuse_a_damaged_folder(damaged, capsys):
    root, path, _, before = damaged
    refused(capsys, report_cli.main([str(root)]), path)
    refused(capsys, deepsea_main(["report", f"root={root}"]), path)
    refused(capsys, report_cli.main([str(path.parent)]), path)
    assert files(root) == before


@pytest.mark.parametrize("damaged", DAMAGES, indirect=True, ids=str)
def test_the_figure_command_refuses_a_damaged_folder(damaged, capsys):
    root, path, _, before = damaged
    for figure in ("tuning", "sizes"):
        argv = [figure, f"root={root}", "dry_run=true"]
        refused(capsys, deepsea_main(argv), path)
    assert files(root) == before


def test_a_cut_curves_png_is_refused(tmp_path):
    out = tmp_path / "cell"
    shutil.copytree(ROOT / "results" / "paper" / "tuning" / "CartPole-dqn", out)
    folder.check_whole(out)
    damage(out / folder.CURVES, "cut")
    with pytest.raises(ValueError, match="curves.png is not a whole PNG"):
        folder.check_whole(out)


def test_a_folder_of_other_shapes_is_refused(tmp_path):
    out = tmp_path / "cell"
    shutil.copytree(FIXTURE / CELL, out)
    config = json.loads((out / folder.CONFIG).read_text())
    config["runs"][0]["seeds"] += 1
    (out / folder.CONFIG).write_text(json.dumps(config))
    with pytest.raises(ValueError, match="summary.json does not hold"):
        folder.check_whole(out)


@pytest.mark.parametrize("root", ["results", "tests/fixtures"])
def test_the_committed_folders_are_whole(root):
    folder.check_tree(ROOT / root)
