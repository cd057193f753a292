"""Config validation, the CLI's exit codes and the run directory."""
import csv
import json
import math
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import torchcrack as tc
from torchcrack.run import config, rundir
from torchcrack.data import writer as dataset, design, statistics
from torchcrack.cli import main

TINY = """
[lattice]
n = 8
L = 6.0
[model]
mu = 1.0
tau = 0.01
Cs = 0.5
[run]
name = "tiny"
C_end = 1.3
dt_max = 2e-3
snapshots = [0.5, 1.3]
[sweep]
Cs = [0.5, inf]
"""


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ("[model]\nmu = -1.0\n", "[model] mu"),
    ("[model]\nmu = 0.0\n", "[model] mu"),
    ("[model]\ntau = -0.1\n", "[model] tau"),
    ("[model]\nCs = 0.0\n", "[model] Cs"),
    ("[model]\nCs = nan\n", "[model] Cs"),
    ("[model]\nmu = inf\n", "[model] mu"),
    ("[lattice]\nn = 2\n", "[lattice] n"),
    ("[lattice]\nn = 2.5\n", "[lattice] n"),
    ("[run]\nC_end = 0.0\n", "[run] C_end"),
    ("[run]\nC_end = 2.0\nsnapshots = [3.0]\n", "[run] snapshots"),
    ("[run]\nsnapshots = [0.0]\n", "[run] snapshots"),
    ("[run]\ndt_max = inf\n", "[run] dt_max"),
    ("[run]\ncolor = 1\n", "[run] color"),
    ("[physics]\nmu = 1\n", "[physics]"),
    ("[model]\nmu = \"soft\"\n", "[model] mu"),
    ("[sweep]\ntau = [0.01, -1.0]\n", "[sweep] tau"),
    ("[run]\nintegrator = \"rk4\"\n", "[run] integrator"),
    ("[lattice]\nseed = -1\n", "[lattice] seed"),
    ("[sweep]\nseed = [0, -3]\n", "[sweep] seed"),
    ("[lattice]\nhull_quality = 0.95\n", "[lattice] hull_quality"),
    ("[run]\ndt_growth = 0.5\n", "[run] dt_growth"),
]


@pytest.mark.parametrize("text,key", BAD)
def test_bad_config_exits_2_and_names_key(rejects, text, key):
    rejects(text, key)


def test_bad_override_and_missing_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--quiet"]) == 2
    assert "not found" in capsys.readouterr().err
    p = write(tmp_path, TINY)
    assert main(["run", str(p), "--set", "model.mu=-2", "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert "[model] mu" in capsys.readouterr().err
    assert main(["run", str(p), "--set", "nodot=1", "--quiet"]) == 2


def test_resolved_config_round_trips(tmp_path):
    cfg = config.load(write(tmp_path, TINY))
    again = config.from_dict(__import__("tomllib").loads(config.to_toml(cfg)))
    assert again == cfg
    assert [m["Cs"] for m in cfg.members()] == [0.5, float("inf")]


def test_run_directory_and_reproducibility(tmp_path):
    p = write(tmp_path, TINY)
    dirs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        assert main(["run", str(p), "--out", str(out), "--quiet"]) == 0
        dirs.append(out)
    a = dirs[0]
    man = json.loads((a / "manifest.json").read_text())
    assert man["status"] == "complete" and man["layers"] == 2
    for k in ("torchcrack", "torch", "numpy", "python", "start", "end", "wall_seconds"):
        assert man[k]
    lat = np.load(a / "lattice.npz")
    N, M = lat["points"].shape[0], lat["triangles"].shape[0]
    assert lat["tri_area"].shape == (M,) and lat["site_area"].shape == (N,)
    rows = list(csv.DictReader(open(a / "members.csv")))
    assert [r["status"] for r in rows] == ["complete", "complete"]
    assert list(rows[0]) == ["member", "mu", "tau", "Cs", "seed", "status", "first_break_C", "n_broken_final"]
    series = list(csv.DictReader(open(a / "series.csv")))
    assert list(series[0]) == ["member", "step", "C", "dt", "energy", "n_broken", "n_slip", "cg_iters", "rejected"]
    last = [r for r in series if r["member"] == "0"][-1]
    assert int(last["n_broken"]) == int(rows[0]["n_broken_final"])
    snap = np.load(a / "snapshots" / "m000.npz")
    assert snap["C"].tolist() == [0.5, 1.3]
    assert snap["broken"].shape == (2, M) and snap["e1"].shape == (2, M)
    assert snap["slipping"].shape == (2, N) and snap["u"].shape == (2, N, 2) and snap["w"].shape == (2, N, 2)
    assert sorted(x.name for x in (a / "images").iterdir()) == [
        "m000_C000.500.png", "m000_C001.300.png", "m001_C000.500.png", "m001_C001.300.png"]
    # the config as given, with the automatic worker count resolved (one process for this small run)
    asked = config.load(p)
    assert asked.run.workers == 0 and config.load(a / "config.toml").run.workers == 1
    assert config.load(a / "config.toml") == rundir.resolved(asked)
    b = dirs[1]
    for name in ("series.csv", "members.csv"):
        assert (a / name).read_text() == (b / name).read_text()
    for k, v in np.load(a / "snapshots" / "m001.npz").items():
        assert np.array_equal(v, np.load(b / "snapshots" / "m001.npz")[k])


def test_unrequested_outputs_are_not_made(tmp_path):
    """images = false draws nothing; no snapshots requested stores none; the results are unchanged."""
    p = write(tmp_path, TINY)
    full, bare = tmp_path / "full", tmp_path / "bare"
    assert main(["run", str(p), "--out", str(full), "--quiet"]) == 0
    assert main(["run", str(p), "--out", str(bare), "--quiet", "--set", "run.images=false"]) == 0
    assert not (bare / "images").exists() and len(list((full / "images").iterdir())) == 4
    for name in ("series.csv", "members.csv"):
        assert (bare / name).read_text() == (full / name).read_text()
    none = tmp_path / "none"
    assert main(["run", str(p), "--out", str(none), "--quiet", "--set", "run.snapshots=[]"]) == 0
    assert list((none / "snapshots").iterdir()) == [] and list((none / "images").iterdir()) == []
    assert json.loads((none / "manifest.json").read_text())["status"] == "complete"


def test_existing_out_dir_refused(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "x").write_text("keep")
    assert main(["run", str(write(tmp_path, TINY)), "--out", str(out), "--quiet"]) == 2
    assert (out / "x").read_text() == "keep"
    assert main(["run", str(write(tmp_path, TINY)), "--out", str(out / "x"), "--quiet"]) == 2
    assert (out / "x").read_text() == "keep"


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_module_entry_point(tmp_path):
    r = subprocess.run([sys.executable, "-m", "torchcrack", "run", str(write(tmp_path, "[model]\nmu = -1\n"))],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "[model] mu" in r.stderr


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_sigterm_leaves_an_interrupted_manifest(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "torchcrack", "run", str(write(tmp_path, TINY)),
                             "--out", str(out), "--quiet", "--set", "run.C_end=1000.0", "--set", "run.snapshots=[]",
                             "--set", "run.checkpoint_seconds=0.5"],
                            stderr=subprocess.PIPE, text=True)
    series = out / "series.part0.csv"
    for _ in range(600):
        if series.exists() and series.stat().st_size > 200:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM and "terminated" in err
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "interrupted" and "Terminated" in man["error"] and man["end"]
    assert {r["status"] for r in csv.DictReader(open(out / "members.csv"))} == {"pending"}   # nothing looks complete


def test_interrupted_run_keeps_finished_work_and_says_interrupted(tmp_path):
    from torchcrack.run import rundir
    cfg = config.load(write(tmp_path, TINY))

    def progress(info):
        # the two layers' mean C at 0.95, neither beyond C_end = 1.3: both are past the 0.5 snapshot
        if info["C"] >= 0.95:
            raise KeyboardInterrupt

    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        rundir.run(cfg, out, progress=progress)
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "interrupted" and "KeyboardInterrupt" in man["error"]
    rows = list(csv.reader(open(out / "series.part0.csv")))    # series.csv is written when the run ends
    assert len(rows) > 100
    assert np.load(out / "snapshots" / "m000.npz")["C"].tolist() == [0.5]
    assert {r["status"] for r in csv.DictReader(open(out / "members.csv"))} == {"pending"}   # nothing looks complete
    assert main(["run", "--resume", str(out), "--quiet"]) == 0                 # and it continues


def test_seed_sweep_writes_one_lattice_per_seed(tmp_path):
    text = TINY.replace("Cs = [0.5, inf]", "seed = [0, 1]").replace("C_end = 1.3", "C_end = 0.2") \
        .replace("snapshots = [0.5, 1.3]", "snapshots = [0.2]")
    out = tmp_path / "seeds"
    assert main(["run", str(write(tmp_path, text)), "--out", str(out), "--quiet"]) == 0
    a, b = np.load(out / "lattice_seed0.npz"), np.load(out / "lattice_seed1.npz")
    assert not np.array_equal(a["points"], b["points"])
    assert np.array_equal(np.load(out / "lattice.npz")["points"], a["points"])
    assert [r["seed"] for r in csv.DictReader(open(out / "members.csv"))] == ["0", "1"]


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_workers_give_the_same_run_as_one_process(tmp_path):
    p = write(tmp_path, TINY.replace("C_end = 1.3", "C_end = 1.1").replace("[0.5, 1.3]", "[0.5, 1.1]"))
    one, two = tmp_path / "one", tmp_path / "two"
    assert main(["run", str(p), "--out", str(one), "--quiet"]) == 0
    assert main(["run", str(p), "--out", str(two), "--quiet", "--set", "run.workers=2"]) == 0
    assert (one / "series.csv").read_text() == (two / "series.csv").read_text()
    assert (one / "members.csv").read_text() == (two / "members.csv").read_text()
    assert not list(two.glob("series.part*"))
    for m in ("m000", "m001"):
        a, b = np.load(one / "snapshots" / f"{m}.npz"), np.load(two / "snapshots" / f"{m}.npz")
        assert all(np.array_equal(a[k], b[k]) for k in a)


_FIXED = dict(mu=1.0, tau=0.01, Cs=0.5)


@pytest.mark.parametrize("table,key,value,api", [
    ("run", "dt_max", "inf", lambda: tc.Settings(dt_max=math.inf).check()),
    ("run", "dt_min", "0.5", lambda: tc.Settings(dt_min=0.5).check()),
    ("run", "locate", '"newton"', lambda: tc.Settings(locate="newton").check()),
    ("lattice", "jitter", "0.7", lambda: tc.make_lattice(jitter=0.7)),
    ("model", "tau", "-1.0", lambda: tc.Layers.of(1.0, -1.0, 0.5)),
    ("sweep", "samples", "0", lambda: design.random_design(0, 0, {}, _FIXED)),
    ("sweep", "root_seed", "-1", lambda: design.random_design(-1, 1, {}, _FIXED)),
    ("sweep", "Cs", "{min = 1.0, max = 0.5}", lambda: design.random_design(0, 1, {"Cs": design.Range(1.0, 0.5)}, _FIXED)),
    ("sweep", "tau", "{min = 0.0, max = 0.5, log = true}",
     lambda: design.random_design(0, 1, {"tau": design.Range(0.0, 0.5, True)}, _FIXED)),
    ("sweep", "mu", "{min = 0.0, max = 1.0}", lambda: design.random_design(0, 1, {"mu": design.Range(0.0, 1.0)}, _FIXED)),
    ("sweep", "Cs", '{min = 0.1, max = nan}', lambda: design.random_design(0, 1, {"Cs": design.Range(0.1, math.nan)}, _FIXED)),
    # numbers spelled as strings are not numbers (float("5") would pass them, and "{:g}" then crash)
    ("sweep", "Cs", '{min = "5", max = "10"}', lambda: design.random_design(0, 1, {"Cs": design.Range("5", "10")}, _FIXED)),
    ("dataset", "resolution", "4", lambda: dataset.Writer(Path("unused"), None, 4)),
    ("dataset", "fields", '["e1", "pressure"]', lambda: dataset.Writer(Path("unused"), None, 64, ("e1", "pressure"))),
    ("dataset", "fields", '["e1", "e1"]', lambda: dataset.Writer(Path("unused"), None, 64, ("e1", "e1"))),
    ("dataset", "min_triangles", "0", lambda: statistics.cells(None, [], 0)),
])
def test_one_rule_reported_by_argument_name_and_by_toml_key(table, key, value, api):
    """The API and the config check apply the same rule: the same message, only the place named differs."""
    with pytest.raises(ValueError) as from_api:
        api()
    data = {table: {key: tomllib.loads(f"v = {value}")["v"]}}
    if table == "sweep" and key in design.PARAMS:
        data["sweep"]["samples"] = 1
    with pytest.raises(config.ConfigError) as from_toml:
        config.from_dict(data)
    assert str(from_api.value).split(" must be ")[0] in (key, f"{key}.min", f"{key}.max"), from_api.value
    assert str(from_toml.value) == f"[{table}] {from_api.value}"
