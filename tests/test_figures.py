"""torchcrack figures: every expected image appears and shows something; bad input exits 2."""
import json

import numpy as np
import pytest
from matplotlib.image import imread

from torchcrack import cli
from torchcrack.paper import figures, measures
from torchcrack.run import rundir

EXPECTED = {
    "fig07": ["fig07.png"], "fig08_10": ["fig08.png", "fig10.png", "fig10_zoom.png"], "fig09": ["fig09.png"],
    "fig11": ["fig11.png"], "fig12_15": ["fig12.png", "fig13.png", "fig14.png", "fig15.png"],
    "fig16_17": ["fig16.png", "fig17.png"], "fig18": ["fig18.png", "fig18_angles.png"],
    "firstbreak": ["firstbreak.png"], "crackspeed": ["crackspeed.png"],
}


def not_blank(path):
    img = imread(path)[..., :3]
    # a drawn panel has many distinct grey levels and some dark ink (cracks, axes, lines)
    return img.std() > 0.02 and (img.mean(-1) < 0.3).mean() > 1e-3


def check(out, names):
    summary = json.loads((out / "summary.json").read_text())
    for n in names:
        assert sorted(p.split("/")[-1] for p in summary[n]["images"]) == sorted(EXPECTED[n])
        for f in EXPECTED[n]:
            assert (out / f).stat().st_size > 5000 and not_blank(out / f), f
    return summary


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_quick_pattern_and_series_figures(tmp_path, capsys):
    assert cli.main(["figures", "--quick", "--only", "fig09", "--out", str(tmp_path), "--quiet"]) == 0
    s = check(tmp_path, ["fig09"])
    assert s["fig09"]["quick"] and 1.0 < s["fig09"]["first_break_C"] < 1.1
    assert np.load(tmp_path / "runs" / "fig09" / "removals" / "m000.npz")["C"][0] == s["fig09"]["first_break_C"]
    # a second call reuses the run (no new run directory), and a different config is refused
    assert figures.make(tmp_path, quick=True, only=["fig09"])["fig09"]["first_break_C"] == s["fig09"]["first_break_C"]
    with pytest.raises(FileExistsError, match=r"another config .*\(model\.mu differs\)"):
        figures.make(tmp_path, quick=True, only=["fig09"], overrides=("model.mu=0.5",))
    with pytest.raises(FileExistsError, match=r"\(run\.cg_tol differs\)"):     # a [run] key that is not a HOW key
        figures.make(tmp_path, quick=True, only=["fig09"], overrides=("run.cg_tol=1e-9",))
    # the keys that only say how a run executes (those a resume may change) do not make another
    # config: the run is reused, not rerun; every HOW key needs a value here
    manifest = tmp_path / "runs" / "fig09" / "manifest.json"
    before = manifest.stat().st_mtime_ns
    how = {"run.executor": '"dask"', "run.scheduler": '"tcp://127.0.0.1:1"', "run.threads": "3",
           "run.checkpoint_seconds": "7.0", "run.name": '"elsewhere"'}
    assert rundir.HOW_KEYS == set(how)
    again = figures.make(tmp_path, quick=True, only=["fig09"], overrides=tuple(f"{k}={how[k]}" for k in rundir.HOW_KEYS))
    assert again["fig09"]["first_break_C"] == s["fig09"]["first_break_C"] and manifest.stat().st_mtime_ns == before
    capsys.readouterr()
    assert cli.main(["figures", "--quick", "--only", "fig09", "--out", str(tmp_path), "--quiet",
                     "--set", "model.mu=0.5"]) == 2


def test_bad_input_exits_2_before_running(tmp_path, capsys):
    assert cli.main(["figures", "--only", "fig99", "--out", str(tmp_path)]) == 2
    assert "unknown figure 'fig99'" in capsys.readouterr().err
    assert cli.main(["figures", "--quick", "--out", str(tmp_path), "--set", "model.tau=-1"]) == 2
    assert "tau" in capsys.readouterr().err
    assert not list((tmp_path / "runs").iterdir())


def test_crack_angles_see_lattice_directions():
    from torchcrack import make_lattice
    lat = make_lattice("regular", 20, 10.0, 0.0, 0)
    c = lat.points[lat.triangles].mean(1)
    row = np.abs(c[:, 1] - np.median(c[:, 1])) < 0.3            # one row of triangles: a crack along 0 degrees
    diag = np.abs((c[:, 1] - 5) - np.tan(np.radians(60)) * (c[:, 0] - 5)) < 0.3   # one along 60 degrees
    ang = measures.crack_angles(lat.points, lat.triangles, row | diag, 0.5)
    assert measures.hexatic(ang) > 0.8
    near = np.minimum.reduce([np.abs(ang - a) for a in (0, 60, 120, 180)])
    assert np.mean(near < 5) > 0.6                               # all but the crossing
    # a circular crack on the same regular lattice: directions all round, not the lattice's
    r = np.hypot(c[:, 0] - 5, c[:, 1] - 5)
    ring = measures.crack_angles(lat.points, lat.triangles, np.abs(r - 3.5) < 0.3, 0.5)
    assert len(ring) > 20 and measures.hexatic(ring) < 0.3
    assert np.histogram(ring, bins=6, range=(0, 180))[0].min() > 0


@pytest.mark.slow
def test_quick_whole_set(tmp_path):
    figures.make(tmp_path, quick=True)
    check(tmp_path, list(EXPECTED))
