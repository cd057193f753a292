"""The shipped scenes: package data read by name, so an installed wheel runs them anywhere."""
from __future__ import annotations

from pathlib import Path

import pytest

from torchcrack.run import config, scenes
from torchcrack.cli import main


def test_every_scene_is_a_valid_config_and_the_repository_link_points_at_them():
    names = scenes.names()
    assert scenes.DEFAULT in names and "paper/fig07" in names and len(names) >= 13
    for n in names:
        config.load(scenes.path(n))              # each is a config the run accepts
        assert scenes.summary(n)                 # and says what it is
    repo_link = Path(__file__).resolve().parent.parent / "configs"
    if repo_link.exists():                       # a clone: configs/ is the package's folder
        assert sorted(p.name for p in repo_link.glob("*.toml")) == \
            sorted(p.name for p in scenes.folder().glob("*.toml"))


def test_a_config_argument_is_a_file_first_then_a_scene(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert scenes.find("quick") == scenes.path("quick")
    assert scenes.find("paper/fig07.toml") == scenes.path("paper/fig07")
    (tmp_path / "quick").write_text("[lattice]\nn = 10\n")           # a file of that name wins
    assert scenes.find("quick") == Path("quick")
    assert scenes.find("nothing.toml") == Path("nothing.toml")        # config.load then says not found
    with pytest.raises(FileNotFoundError, match="the scenes are: .*quick, .*paper/fig07"):
        scenes.path("nothing")


def test_scenes_lists_and_copies(tmp_path, capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(scenes.names()) and any(l.startswith("quick") and "(the default)" in l for l in out)
    assert main(["scenes", "--copy", "paper/fig07", str(tmp_path)]) == 0
    assert (tmp_path / "fig07.toml").read_text() == scenes.path("paper/fig07").read_text()
    assert main(["scenes", "--copy", "paper/fig07", str(tmp_path)]) == 2          # never overwritten
    assert "exists" in capsys.readouterr().err
    assert main(["scenes", "--copy", "nope", str(tmp_path)]) == 2
    assert "no scene named 'nope'" in capsys.readouterr().err


def test_run_alone_takes_the_default_scene(tmp_path, capsys, monkeypatch):
    """`torchcrack run` with no CONFIG runs the default scene (shortened here by --set)."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--set", "run.C_end=0.05", "--set", "run.snapshots=[]", "--set", "lattice.n=10",
                 "--out", "q", "--quiet"]) == 0
    assert capsys.readouterr().out.startswith("q: complete in ")
    assert config.load(tmp_path / "q" / "config.toml").run.name == config.load(scenes.path("quick")).run.name
