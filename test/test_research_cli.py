"""The studies' command (``python research STUDY``): apart from sky-filter-train, reading the
same sample stores with a model file's recipe."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from helpers import RESEARCH

pytestmark = pytest.mark.study

STUDIES = ["few-shot", "learning-curve", "forest-size"]


@pytest.mark.parametrize("study", STUDIES)
def test_the_model_read_by_default_is_the_shipped_one_from_any_folder(study, tmp_path,
                                                                      monkeypatch):
    from research.cli import build_parser
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH

    monkeypatch.chdir(tmp_path)
    args = build_parser().parse_args([study, "--out", "store"])
    assert Path(args.model) == DEFAULT_MODEL_PATH and Path(args.model).is_file()


@pytest.mark.parametrize("study", STUDIES)
def test_a_study_of_a_folder_without_a_store_says_to_extract_first(study, tmp_path, capsys):
    from research.cli import main

    assert main([study, "--out", str(tmp_path)]) == 2
    assert "no sample files" in capsys.readouterr().err  # not a label convention mismatch


def test_the_studies_left_the_training_command():
    """sky-filter-train keeps the product commands; a study named to it is refused."""
    from sky_filter_training.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(commands) == {"extract", "fit", "card", "mask", "run"}


def test_the_command_runs_from_any_folder(tmp_path):
    run = subprocess.run([*RESEARCH, "--help"], capture_output=True, text=True, timeout=60,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert all(s in run.stdout for s in [*STUDIES, "blur"])
