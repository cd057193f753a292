"""The run's dataset/: loads in one line (datasets, pandas, CrackDataset), masks match the triangles."""
import json
import shutil

import numpy as np
import pytest
import torch

from torchcrack.run import config, rundir
from torchcrack import data
from torchcrack.data import writer as dataset, raster

TINY = """
[lattice]
n = 12
L = 6.0
[model]
tau = 0.01
[run]
name = "tiny"
C_end = 1.5
snapshots = [1.2, 1.5]
images = false
[sweep]
Cs = [0.4, 1.0]
[dataset]
resolution = 48
fields = ["e1", "slip"]
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ds")
    (tmp / "c.toml").write_text(TINY)
    return rundir.run(config.load(tmp / "c.toml"), tmp / "run")


def lattice_of(run):
    z = np.load(run / "lattice.npz")
    from torchcrack import make_lattice
    cfg = config.load(run / "config.toml")
    lat = make_lattice(cfg.lattice.kind, cfg.lattice.n, cfg.lattice.L, cfg.lattice.jitter, 0)
    assert np.array_equal(lat.points, z["points"])
    return lat


def test_rows_point_at_files_and_status_is_complete(run_dir):
    root = run_dir / "dataset"
    df = data.load(root)
    assert len(df) == 2 * 2 and df["sample"].tolist() == [0, 1, 2, 3]
    for _, r in df.iterrows():
        assert (root / r["file_name"]).is_file() and (root / r["fields_file"]).is_file()
    assert "." not in df["file_name"][0].split("/")[-1][:-4]          # neutral names: a running id
    man = json.loads((run_dir / "manifest.json").read_text())
    assert man["dataset"]["status"] == "complete" and man["dataset"]["samples"] == 4
    card = (root / "README.md").read_text()
    import yaml
    head = yaml.safe_load(card.split("---")[1])
    assert head["dataset_info"]["splits"][0]["num_examples"] == 4 and head["license"]
    from torchcrack.data.card import IMAGE_COLUMNS          # *file_name columns load as images
    assert {f["name"] for f in head["dataset_info"]["features"]} == {IMAGE_COLUMNS.get(c, c) for c in df.columns}
    assert "Status: **complete**" in card
    members = {int(m["member"]): m for m in __import__("csv").DictReader(open(run_dir / "members.csv"))}
    for _, r in df.iterrows():
        assert r["status"] == members[r["member"]]["status"]
        assert r["first_break_C"] == pytest.approx(float(members[r["member"]]["first_break_C"]), nan_ok=True)
    s = __import__("pandas").read_parquet(root / "series.parquet")
    assert len(s) == sum(1 for _ in open(run_dir / "series.csv")) - 1
    assert (root / "overview.png").stat().st_size > 0


def test_masks_and_fields_agree_with_the_triangles(run_dir):
    from PIL import Image
    lat = lattice_of(run_dir)
    pm = raster.lattice_map(lat, 48)
    df = data.load(run_dir / "dataset")
    for _, r in df.iterrows():
        snap = np.load(run_dir / "snapshots" / f"m{r['member']:03d}.npz")
        k = r["snapshot"]
        assert snap["C"][k] == r["C"]
        img = np.asarray(Image.open(run_dir / "dataset" / r["file_name"]))
        assert np.array_equal(img, raster.mask(pm, snap["broken"][k]))
        # white pixels cover the broken area (pixel-centre sampling)
        h2 = (6.0 / 48) ** 2
        assert (img == 255).sum() * h2 == pytest.approx(lat.tri_area[snap["broken"][k]].sum(), rel=0.15, abs=4 * h2)
        f = np.load(run_dir / "dataset" / r["fields_file"])
        assert f.shape == (2, 48, 48) and r["fields"] == "e1,slip"
        # fields are 0 on crack pixels (issue 24: the mask is their validity channel)
        crack = img > 0
        assert np.array_equal(f[0], np.where(crack, 0, raster.triangle_field(pm, snap["e1"][k])))
        assert np.allclose(f[1], np.where(crack, 0, raster.site_field(pm, np.linalg.norm(snap["w"][k], axis=-1))))
        st = dataset.statistics.snapshot(lat, snap["broken"][k], snap["slipping"][k])
        assert r["n_cells"] == st["n_cells"] and r["crack_length"] == pytest.approx(st["crack_length"])
    assert df.groupby("member")["n_cells"].max().max() >= 2            # it cracked


def test_huggingface_datasets_loads_every_column(run_dir, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    ds = datasets.load_dataset("imagefolder", data_dir=str(run_dir / "dataset"), cache_dir=str(tmp_path / "hf"))
    df = data.load(run_dir / "dataset")
    from torchcrack.data.card import IMAGE_COLUMNS
    assert sorted(ds) == sorted(set(df["split"]))                 # one split per folder (issue 24)
    train = ds["train"]
    assert set(train.column_names) == {IMAGE_COLUMNS.get(c, c) for c in df.columns}
    assert len(train) == (df["split"] == "train").sum()
    row = train[1]
    r = df[df["sample"] == row["sample"]].iloc[0]
    assert row["C"] == r["C"] and row["cell_areas"] == pytest.approx(r["cell_areas"].tolist())
    from PIL import Image
    assert np.array_equal(np.asarray(row["image"]), np.asarray(Image.open(run_dir / "dataset" / r["file_name"])))


def test_crack_dataset_through_a_dataloader_with_two_workers(run_dir):
    ds = data.CrackDataset(run_dir / "dataset", fields=("slip",))
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2)
    batches = list(loader)
    assert sum(len(b["C"]) for b in batches) == 4
    b = batches[0]
    assert b["image"].shape == (3, 2, 48, 48) and b["params"].shape == (3, 3)
    assert set(b["image"][:, 0].unique().tolist()) <= {0.0, 1.0}
    one = ds[1]
    f = np.load(run_dir / "dataset" / ds.meta["fields_file"][1])
    assert torch.equal(one["image"][1], torch.from_numpy(f[1]))
    assert torch.equal(b["image"][1], one["image"])
    assert one["params"].tolist() == [ds.meta["mu"][1], ds.meta["tau"][1], ds.meta["Cs"][1]]
    assert one["stats"]["n_cells"] == ds.meta["n_cells"][1]
    with_series = data.CrackDataset(run_dir / "dataset", series=True, transform=lambda it: it)[3]
    assert with_series["series"]["C"][-1] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="e1x"):
        data.CrackDataset(run_dir / "dataset", fields=("e1x",))


def test_jsonl_fallback_without_pyarrow(run_dir, tmp_path, monkeypatch):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    (copy / "dataset" / "metadata.parquet").unlink()
    monkeypatch.setattr(dataset, "have_pyarrow", lambda: False)
    cfg = config.load(copy / "config.toml")
    results = {0: dict(status="complete", first_break_C=1.0), 1: dict(status="complete", first_break_C=1.1)}
    info = dataset.finalize(copy, cfg, cfg.members(), results, True)
    assert info["metadata"] == "metadata.jsonl" and info["status"] == "complete"
    a, b = data.load(copy / "dataset"), data.load(run_dir / "dataset")
    assert a["file_name"].tolist() == b["file_name"].tolist()
    assert np.allclose(a["crack_length"], b["crack_length"]) and (copy / "dataset" / "series.csv").exists()


def test_interrupted_run_leaves_an_incomplete_dataset(tmp_path):
    (tmp_path / "c.toml").write_text(TINY)
    cfg = config.load(tmp_path / "c.toml")
    seen = []

    def progress(info):
        seen.append(info["C"])
        if info["C"] > 1.3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        rundir.run(cfg, tmp_path / "cut", progress=progress)
    root = tmp_path / "cut" / "dataset"
    man = json.loads((tmp_path / "cut" / "manifest.json").read_text())
    assert man["status"] == "interrupted" and man["dataset"]["status"] == "incomplete"   # resumable (issue 9)
    df = data.load(root)
    # some of the 4 samples, each member's a prefix of its snapshots (the layers do not keep pace:
    # one in a calm stretch takes up to ahead.H_MAX steps per pass, so the mean C says little of each)
    assert 1 <= len(df) < 4
    for _, shots in df.groupby("member")["snapshot"]:
        assert sorted(shots) == list(range(len(shots)))
    assert all((root / f).is_file() for f in df["file_name"])
    assert "Status: **incomplete**" in (root / "README.md").read_text()
    assert set(df["status"]) == {"not finished"}


def test_dataset_off(tmp_path):
    (tmp_path / "c.toml").write_text(TINY.replace("C_end = 1.5", "C_end = 0.3").replace("[1.2, 1.5]", "[0.3]")
                                     + "write = false\n")
    out = rundir.run(config.load(tmp_path / "c.toml"), tmp_path / "off")
    assert not (out / "dataset").exists() and "dataset" not in json.loads((out / "manifest.json").read_text())


def test_stats_cli_matches_the_dataset(run_dir, capsys):
    import pandas as pd
    from torchcrack.cli import main
    assert main(["stats", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "n_cells" in out and "stats.csv (4 snapshots)" in out
    st = pd.read_csv(run_dir / "stats.csv")
    meta = data.load(run_dir / "dataset")
    assert st["C"].tolist() == meta["C"].tolist()
    for c in ("n_cells", "n_junctions", "crack_length", "sticky_area"):
        assert np.allclose(st[c], meta[c])
    assert (run_dir / "stats.png").stat().st_size > 0
    assert main(["stats", str(run_dir / "nope")]) == 2


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_two_workers_write_the_same_dataset(run_dir, tmp_path):
    (tmp_path / "c.toml").write_text(TINY.replace('name = "tiny"', 'name = "tiny"\nworkers = 2'))
    two = rundir.run(config.load(tmp_path / "c.toml"), tmp_path / "two")
    a, b = data.load(run_dir / "dataset"), data.load(two / "dataset")
    assert a.drop(columns=["cell_areas"]).equals(b.drop(columns=["cell_areas"]))
    for f in a["file_name"]:
        assert (run_dir / "dataset" / f).read_bytes() == (two / "dataset" / f).read_bytes()
