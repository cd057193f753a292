"""Issue 24: a dataset ML users can adopt. Splits by layer without leakage, stats.json with its
schema, finite bounded channels, instance labels that match the statistics, a card that
describes every column and remakes the same card, forgiving readers, paths kept inside."""
import json
import re
import shutil
import tomllib

import numpy as np
import pytest
import torch

from torchcrack import data, statistics
from torchcrack.data import card, datastats, raster, splits
from torchcrack.run import config, rundir
from torchcrack.run.chunk import lattice_of

# a random design over Cs, tau and mu; root_seed 7 puts its 8 layers in all four splits
RANDOM = """
[lattice]
n = 12
L = 6.0
[run]
name = "ml"
C_end = 1.8
snapshots = [1.2, 1.8]
images = false
[sweep]
samples = 8
root_seed = 7
Cs = {min = 0.3, max = 1.0}
tau = {min = 0.003, max = 0.1, log = true}
mu = {min = 0.5, max = 2.0}
[dataset]
resolution = 48
fields = ["e1", "slip"]
holdout = {Cs = {min = 0.85}}
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from torchcrack.cli import main
    tmp = tmp_path_factory.mktemp("ml")
    (tmp / "c.toml").write_text(RANDOM)
    assert main(["run", str(tmp / "c.toml"), "--out", str(tmp / "run"), "--quiet"]) == 0
    return tmp / "run"


def test_layers_never_span_two_splits_and_keep_theirs_when_the_design_grows(run):
    meta = data.load(run)
    cfg = config.load(run / "config.toml")
    assert set(meta["split"]) == set(splits.ALL)                 # all four present in this design
    per_layer = meta.groupby("member")["split"].nunique()
    assert (per_layer == 1).all()                                 # a layer never spans two splits
    want = splits.of_config(cfg)
    for _, r in meta.iterrows():
        assert r["split"] == want[r["member"]]
        assert r["file_name"].startswith(r["split"] + "/masks/") and (run / "dataset" / r["file_name"]).is_file()
        assert (r["split"] == "holdout") == (r["Cs"] >= 0.85)
    # growing the design (samples 8 -> 40) moves no layer; the new ones are spread over the splits
    grown = config.from_dict(tomllib.loads(RANDOM.replace("samples = 8", "samples = 40")))
    big = splits.of_config(grown)
    assert all(big[m] == s for m, s in want.items())
    # the fractions hold over many layers (binomial)
    many = [splits.assign(dict(member=i, mu=1, tau=1, Cs=0.5), 3) for i in range(4000)]
    assert abs(many.count("train") / 4000 - 0.8) < 0.03 and abs(many.count("test") / 4000 - 0.1) < 0.02


def test_load_dataset_gives_a_dataset_dict_of_the_splits(run, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    root = run / "dataset"
    meta = data.load(root)
    ds = datasets.load_dataset("imagefolder", data_dir=str(root), cache_dir=str(tmp_path / "a"))
    assert sorted(ds) == ["test", "train", "validation"]           # the one-liner: the three folders
    for s in ds:
        assert sorted(ds[s]["sample"]) == sorted(meta.loc[meta["split"] == s, "sample"])
    row = ds["train"][0]
    r = meta[meta["sample"] == row["sample"]].iloc[0]
    from PIL import Image
    cells = np.asarray(row["cells"])
    assert cells.dtype == np.uint16 and np.array_equal(cells, np.asarray(Image.open(root / r["cells_file_name"])))
    assert np.array_equal(np.asarray(row["skeleton"]), np.asarray(Image.open(root / r["skeleton_file_name"])))
    # the card's configs add the held-out split (load_dataset of the folder itself)
    full = datasets.load_dataset(str(root), cache_dir=str(tmp_path / "b"))
    assert sorted(full) == sorted(splits.ALL) and len(full["holdout"]) == (meta["split"] == "holdout").sum()


def test_stats_json_has_its_schema_and_the_train_moments(run):
    st = data.stats(run)                                          # schema-checked
    root = run / "dataset"
    meta = data.load(root, split="train")
    masks = np.stack([np.asarray(__import__("PIL.Image").Image.open(root / f)) > 0 for f in meta["file_name"]])
    fields = np.stack([np.load(root / f) for f in meta["fields_file"]])
    tr = st["splits"]["train"]
    assert st["channels"] == ["mask", "e1", "slip"] and tr["samples"] == len(meta)
    assert tr["crack_pixel_fraction"] == pytest.approx(masks.mean())
    for i, c in enumerate(("e1", "slip")):
        x = fields[:, i].astype(np.float64)
        assert tr["channels"][c]["mean"] == pytest.approx(x.mean())
        assert tr["channels"][c]["std"] == pytest.approx(x.std(), rel=1e-6)
        assert tr["channels"][c]["max"] == pytest.approx(x.max())
    assert tr["layers"] == meta["member"].nunique()
    assert tr["parameters"]["Cs"]["max"] == pytest.approx(meta["Cs"].max())
    assert st["parameters"]["Cs"]["swept"] and st["parameters"]["mu"]["swept"]
    bad = json.loads(json.dumps(st))
    del bad["splits"]["test"]["channels"]["e1"]["std"]
    with pytest.raises(ValueError, match="splits.test.channels.e1"):
        datastats.check(bad)


def test_field_channels_are_finite_and_bounded_with_zero_on_cracks(run):
    root = run / "dataset"
    from PIL import Image
    for _, r in data.load(root).iterrows():
        f = np.load(root / r["fields_file"])
        crack = np.asarray(Image.open(root / r["file_name"])) > 0
        assert np.isfinite(f).all()
        assert (f[:, crack] == 0).all()
        assert 0 <= f[0].min() and f[0].max() < 0.5                # e1 of unbroken triangles: below breaking
        assert f[1].min() >= 0
        assert r["cracked"] == crack.any()


def test_cell_labels_match_the_statistics_for_every_snapshot(run):
    from PIL import Image
    from skimage import measure
    root = run / "dataset"
    cfg = config.load(run / "config.toml")
    lat = lattice_of(cfg.lattice, 0)
    pm = raster.lattice_map(lat, cfg.dataset.resolution)
    for _, r in data.load(root).iterrows():
        snap = np.load(run / "snapshots" / f"m{r['member']:03d}.npz")
        broken = snap["broken"][r["snapshot"]]
        cs = statistics.cells(lat, broken, cfg.dataset.min_triangles)
        lab = np.asarray(Image.open(root / r["cells_file_name"]))
        assert lab.dtype == np.uint16
        assert set(np.unique(lab).tolist()) - {0} == set(range(1, r["n_cells"] + 1)) and r["n_cells"] == cs.n_cells
        mask = np.asarray(Image.open(root / r["file_name"])) > 0
        inside = (pm.triangle >= 0) & ~mask
        assert np.array_equal(lab[inside], np.where(cs.labels >= 0, cs.labels + 1, 0)[pm.triangle[inside]])
        assert not (lab[mask] > 0).any()
        # the mask keeps the lattice's separations: no 4-connected intact region holds two cells
        regions = measure.label((pm.triangle >= 0) & ~mask, connectivity=1)
        pairs = np.unique(np.stack([regions[lab > 0], lab[lab > 0]]), axis=1)
        assert len(np.unique(pairs[0])) == pairs.shape[1]
        # and it differs from pixel-centre sampling only by crack pixels on intact triangles
        plain = raster.mask(pm, broken) > 0
        assert not (plain & ~mask).any()
        sk = np.asarray(Image.open(root / r["skeleton_file_name"])) > 0
        assert not (sk & ~mask).any() and sk.any() == mask.any()   # centre lines lie on the cracks


def _body(text):
    return re.sub(r"<!-- provenance -->.*<!-- /provenance -->", "", text, flags=re.S)


def test_card_describes_every_column_and_remakes_itself(run, tmp_path):
    import yaml
    root = run / "dataset"
    text = (root / "README.md").read_text()
    meta = data.load(root)
    for c in meta.columns:
        assert c in card.COLUMN_DOCS and f"| `{c}` |" in text, c
    head = yaml.safe_load(text.split("---")[1])
    assert head["license"] and head["task_categories"] and head["size_categories"]
    assert {d["split"] for d in head["configs"][0]["data_files"]} == set(splits.ALL)
    assert str(run.parent) not in text and "/tmp" not in text      # no path of this machine
    for word in ("Kitsunezaki", "Phys. Rev. E 60, 6449", "torchcrack run config.toml", "## Splits",
                 "## How to evaluate", "## License", "## Citation", "bytes in", "Generated in"):
        assert word in text
    # the command of the card remakes the dataset from its own config.toml: the same card, the same files
    from torchcrack.cli import main
    assert main(["run", str(root / "config.toml"), "--out", str(tmp_path / "again"), "--quiet"]) == 0
    again = tmp_path / "again" / "dataset"
    assert _body((again / "README.md").read_text()) == _body(text)
    for f in meta["file_name"].tolist() + meta["cells_file_name"].tolist():
        assert (again / f).read_bytes() == (root / f).read_bytes()
    assert (tmp_path / "again" / "dataset" / "stats.json").read_text() == (root / "stats.json").read_text()


def test_summary_counts_uncracked_layers_and_missing_statistics(run):
    man = json.loads((run / "manifest.json").read_text())["dataset"]
    meta = data.load(run)
    last = meta.sort_values("snapshot").groupby("member").tail(1)
    assert man["uncracked_layers"] == (~last["cracked"]).sum()
    assert man["rows_missing_stats"] == meta[list(statistics.SCALARS)].isna().any(axis=1).sum()
    assert man["splits"] == {s: int((meta["split"] == s).sum()) for s in splits.ALL}
    text = (run / "dataset" / "README.md").read_text()
    assert f"{man['uncracked_layers']} of 8 layers are uncracked" in text


def test_crack_dataset_serves_a_split_from_a_run_directory(run, tmp_path):
    train = data.CrackDataset(run, split="train", fields=("e1", "slip"), targets=("cells", "skeleton"))
    meta = data.load(run)
    assert len(train) == (meta["split"] == "train").sum() and set(train.meta["split"]) == {"train"}
    it = train[0]
    assert it["image"].shape == (3, 48, 48) and it["cells"].dtype == torch.int64 and it["skeleton"].shape == (48, 48)
    assert it["cells"].max() == it["stats"]["n_cells"] and it["split"] == "train"
    norm = data.CrackDataset(run / "dataset", split="train", fields=("e1",), normalize=True)
    st = data.stats(run)["splits"]["train"]["channels"]["e1"]
    crack = it["image"][0] > 0
    want = torch.where(crack, 0.0, (it["image"][1] - st["mean"]) / st["std"])
    assert torch.allclose(norm[0]["image"][1], want)
    with pytest.raises(ValueError, match="split 'nope'"):
        data.CrackDataset(run, split="nope")
    with pytest.raises(FileNotFoundError, match="neither a dataset folder"):
        data.load(tmp_path)
    # paths in the table stay inside the dataset folder (issue 23, item 8)
    for bad in ("../../etc/passwd", "/etc/passwd", "train/../../x.png"):
        copy = tmp_path / bad.replace("/", "_")
        shutil.copytree(run / "dataset", copy)
        m = data.load(copy)
        m.loc[0, "file_name"] = bad
        m.to_parquet(copy / "metadata.parquet", index=False)
        with pytest.raises(ValueError, match="file_name"):
            data.CrackDataset(copy)


@pytest.mark.parametrize("text,key", [
    ("[dataset]\nsplits = {train = 0.5, validation = 0.1, test = 0.1}\n", "[dataset] splits"),
    ("[dataset]\nsplits = {train = 0.8, dev = 0.2}\n", "[dataset] splits.dev"),
    ("[dataset]\nholdout = {Cx = {min = 0.8}}\n", "[dataset] holdout.Cx"),
    ("[dataset]\nholdout = {Cs = {min = 0.8, max = 0.5}}\n", "[dataset] holdout.Cs.min"),
    ("[dataset]\nholdout = {Cs = 0.8}\n", "[dataset] holdout.Cs"),
    ("[sweep]\nsamples = 4\nCs = {min = -1.0, max = 0.5}\n", "must be finite and > 0"),
])
def test_bad_splits_exit_2_naming_the_key(rejects, text, key):
    rejects(text, key)


def test_stats_cli_takes_the_dataset_folder_and_never_writes_an_empty_table(run, tmp_path, capsys):
    from torchcrack.cli import main
    assert main(["stats", str(run / "dataset")]) == 0
    assert f"{run}: stats.csv (16 snapshots), stats.png" in capsys.readouterr().out
    (tmp_path / "c.toml").write_text(RANDOM.replace("snapshots = [1.2, 1.8]", "snapshots = []"))
    bare = rundir.run(config.load(tmp_path / "c.toml", ["sweep.samples=1", "run.C_end=0.2"]), tmp_path / "bare")
    assert main(["stats", str(bare)]) == 2
    assert "no snapshots" in capsys.readouterr().err and not (bare / "stats.csv").exists()


def test_citation_file_names_this_version():
    import yaml
    from pathlib import Path
    import torchcrack
    cff = yaml.safe_load((Path(__file__).parent.parent / "CITATION.cff").read_text())
    assert cff["version"] == torchcrack.__version__ and cff["preferred-citation"]["doi"] == "10.1103/PhysRevE.60.6449"


@pytest.mark.slow      # trains a CNN for a few epochs
def test_baseline_scores_every_split(run, tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    from torchcrack.data import baseline
    res = baseline.run(run, epochs=3, size=32)
    assert res["targets"] == ["Cs", "log_tau"]
    assert set(res["cnn"]) == set(res["linear"]) == set(splits.ALL)
    for model in ("cnn", "linear"):
        for s, sc in res[model].items():
            assert all(np.isfinite(sc[t]["mae"]) and sc[t]["mae"] >= 0 for t in res["targets"]), (model, s)
    # least squares with an intercept: on its own train split R^2 is in [0, 1]
    assert all(0 <= res["linear"]["train"][t]["r2"] <= 1 for t in res["targets"])
    assert baseline.run(run, epochs=3, size=32) == res                   # seeded: the same scores
    script = Path(__file__).parent.parent / "examples" / "baseline.py"
    p = subprocess.run([sys.executable, str(script), str(run / "dataset"), "--epochs", "1", "--size", "32", "--quiet"],
                       capture_output=True, text=True, env=dict(__import__("os").environ,
                                                                PYTHONPATH=str(script.parent.parent)))
    assert p.returncode == 0 and "| cnn | test |" in p.stdout, p.stderr


def test_out_into_a_finished_run_says_choose_a_new_out_or_grow_it(run, capsys):
    from torchcrack.cli import main
    before = (run / "manifest.json").read_bytes()
    assert main(["run", str(run / "config.toml"), "--out", str(run), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds a finished run (complete)" in err and "new --out" in err
    assert f"grow its random design in place: `torchcrack run --resume {run} --set sweep.samples=N`" in err
    assert (run / "manifest.json").read_bytes() == before


@pytest.mark.slow      # three runs of the design: about 15 s
def test_a_grown_design_keeps_its_first_layers_and_equals_a_fresh_run_of_the_larger_one(run, tmp_path, capsys):
    """samples 8 -> 12 in place: the first 8 layers' files stay byte for byte, every file then equals
    a fresh run of 12 (the manifest and the card's provenance aside); another change, or fewer
    samples, is refused naming the key."""
    import shutil

    from resume_sweep import _files
    from torchcrack.cli import main
    grown = tmp_path / "grown"
    shutil.copytree(run, grown)
    for made_by_stats in ("stats.csv", "stats.png"):        # another test's `torchcrack stats` of the run
        (grown / made_by_stats).unlink(missing_ok=True)
    before = _files(grown)
    assert main(["run", "--resume", str(grown), "--set", "sweep.samples=12", "--set", "run.C_end=2.0",
                 "--quiet"]) == 2
    assert "[run] C_end = 2.0" in capsys.readouterr().err
    assert main(["run", "--resume", str(grown), "--set", "sweep.samples=6", "--quiet"]) == 2
    assert "a design grows, never shrinks" in capsys.readouterr().err
    assert main(["run", "--resume", str(grown), "--set", "sweep.samples=12", "--quiet"]) == 0
    after = _files(grown)
    per_layer = [k for k in before if not k.startswith("dataset/") or "/masks/" in k or "/cells/" in k
                 or "/skeleton/" in k or "/fields/" in k]
    per_layer = [k for k in per_layer if k.split("/")[0] in ("snapshots", "removals", "dataset")]
    assert per_layer and all(after[k] == before[k] for k in per_layer)       # the first layers stay
    (tmp_path / "c12.toml").write_text(RANDOM.replace("samples = 8", "samples = 12"))
    assert main(["run", str(tmp_path / "c12.toml"), "--out", str(tmp_path / "fresh"), "--quiet"]) == 0
    fresh = _files(tmp_path / "fresh")
    assert sorted(after) == sorted(fresh)
    assert [k for k in fresh if fresh[k] != after[k]] == []
    man = json.loads((grown / "manifest.json").read_text())
    assert man["stages"] == [8, 12] and man["resumes"][-1]["grown"] == [8, 12] and man["layers"] == 12
    capsys.readouterr()
    assert main(["run", "--resume", str(grown), "--set", "sweep.samples=12", "--quiet"]) == 0    # requeued: done
    assert "nothing to do" in capsys.readouterr().out


def test_baseline_scores_go_into_the_card_and_replace_the_last(run, tmp_path):
    """And a card written before cards had the section gets one."""
    import shutil
    from torchcrack.data import baseline
    ds = shutil.copytree(run / "dataset", tmp_path / "dataset")
    before = (ds / "README.md").read_text()
    assert "Not fitted on this dataset yet" in before
    res = dict(targets=["Cs"], samples=dict(train=6, test=2),
               linear=dict(train={"Cs": dict(r2=0.5, mae=0.1)}, test={"Cs": dict(r2=0.25, mae=0.2)}),
               cnn=dict(train={"Cs": dict(r2=0.75, mae=0.05)}, test={"Cs": dict(r2=-1.0, mae=0.3)}))
    baseline.record(ds, res, "made by the test")
    once = (ds / "README.md").read_text()
    assert "| cnn | test | 2 | -1.000 | 0.3000 |" in once and "made by the test" in once
    assert "Not fitted" not in once and once.count("## Baseline scores") == 1
    baseline.record(tmp_path, dict(res, samples=dict(train=6, test=3)), "again")       # the run dir works too
    twice = (ds / "README.md").read_text()
    assert "| cnn | test | 3 |" in twice and "| cnn | test | 2 |" not in twice and "made by the test" not in twice
    assert twice.replace("again", "").split("## Baseline scores")[0] == before.split("## Baseline scores")[0]
    # a card from before cards had the section gets one, before "How it was made"
    old = before.split("## Baseline scores")[0] + "## How it was made" + before.split("## How it was made")[1]
    (ds / "README.md").write_text(old)
    baseline.record(ds, res, "into an old card")
    mended = (ds / "README.md").read_text()
    assert mended.count("## Baseline scores") == 1 and "into an old card" in mended
    assert mended.index("## Baseline scores") < mended.index("## How it was made")
    assert mended.replace(mended[mended.index("## Baseline scores"):mended.index("## How it was made")], "") == old
