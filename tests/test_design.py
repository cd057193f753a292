"""Designs of layers: random members depend on the root seed and their index alone; bad designs exit 2."""
import math
import tomllib

import numpy as np
import pytest

from torchcrack.run import chunk, config, rundir
from torchcrack.data import design

from resume_sweep import _files  # noqa: E402  (every output file but the manifest)

RANDOM = """
[model]
mu = 1.0
tau = 0.01
Cs = 0.5
[run]
C_end = 1.0
[sweep]
samples = {N}
root_seed = 7
Cs = {{min = 0.1, max = 1.0}}
tau = {{min = 1e-3, max = 0.2, log = true}}
"""


def cfg_of(text):
    return config.from_dict(tomllib.loads(text))


def test_random_members_depend_on_root_and_index_alone():
    small, big = cfg_of(RANDOM.format(N=5)).members(), cfg_of(RANDOM.format(N=12)).members()
    assert big[:5] == small                                  # N does not change a member
    ranges = {"Cs": design.Range(0.1, 1.0), "tau": design.Range(1e-3, 0.2, True)}
    fixed = dict(mu=1.0, tau=0.01, Cs=0.5)
    # any order, one at a time: the same members
    for i in np.random.default_rng(0).permutation(12):
        assert design.random_member(7, int(i), ranges, fixed) == big[i]
    # the SeedSequence spawning it documents
    ss = np.random.SeedSequence(7).spawn(4)[3].spawn(3)[2]
    assert big[3]["Cs"] == pytest.approx(0.1 + 0.9 * np.random.Generator(np.random.PCG64(ss)).random())
    # a range added for mu leaves the other draws as they were
    with_mu = cfg_of(RANDOM.format(N=5).replace("root_seed = 7", "root_seed = 7\nmu = {min = 0.5, max = 2.0}"))
    assert [(m["Cs"], m["tau"], m["seed"]) for m in with_mu.members()] == [(m["Cs"], m["tau"], m["seed"]) for m in small]
    # chunking over workers regroups members but does not change them
    for w in (1, 3):
        regrouped = sorted((m for c in chunk.plan(big, len(big), w) for m in c.members), key=lambda m: m["member"])
        assert regrouped == big


def test_random_members_cover_their_ranges():
    ms = cfg_of(RANDOM.format(N=400)).members()
    Cs = np.array([m["Cs"] for m in ms])
    tau = np.array([m["tau"] for m in ms])
    assert Cs.min() >= 0.1 and Cs.max() <= 1.0 and abs(Cs.mean() - 0.55) < 0.05
    # log-uniform: log tau uniform, median near the geometric mean
    assert tau.min() >= 1e-3 and tau.max() <= 0.2
    assert abs(np.median(np.log(tau)) - 0.5 * (math.log(1e-3) + math.log(0.2))) < 0.35
    assert all(m["mu"] == 1.0 for m in ms)                  # no range: the [model] value
    assert {m["seed"] for m in ms} == {0}                   # one lattice, the [lattice] seed's (issue 24)


def test_random_members_share_a_lattice_and_batch_unless_seeds_are_listed():
    """Issue 24, item 6: a random design runs in batches; ``[sweep] seed = [...]`` deals lattice
    seeds round robin (member i: seed[i % k]), independent of N, each seed's members batched."""
    shared = cfg_of(RANDOM.format(N=40)).members()
    assert len(chunk.plan(shared, 16, 1)) == 3                      # 40 layers in batches of 16, 16, 8
    text = RANDOM.format(N=40).replace("root_seed = 7", "root_seed = 7\nseed = [5, 6, 9]")
    seeded = cfg_of(text).members()
    assert [m["seed"] for m in seeded[:6]] == [5, 6, 9, 5, 6, 9]
    assert [{k: m[k] for k in ("mu", "tau", "Cs")} for m in seeded] == \
        [{k: m[k] for k in ("mu", "tau", "Cs")} for m in shared]        # the seeds leave the draws alone
    assert cfg_of(text.replace("samples = 40", "samples = 7")).members() == seeded[:7]
    plan = chunk.plan(seeded, 16, 1)
    assert sorted(len(c.members) for c in plan) == [13, 13, 14] and all(
        len({m["seed"] for m in c.members}) == 1 for c in plan)
    one_each = cfg_of(RANDOM.format(N=5).replace("root_seed = 7", "root_seed = 7\nseed = [0, 1, 2, 3, 4]")).members()
    assert len(chunk.plan(one_each, 16, 1)) == 5                     # one lattice per member: no batch


def test_random_design_round_trips_through_toml():
    cfg = cfg_of(RANDOM.format(N=3))
    again = config.from_dict(tomllib.loads(config.to_toml(cfg)))
    assert again == cfg and again.members() == cfg.members()
    cart = cfg_of("[sweep]\nCs = [0.2, 0.4]\n")
    assert config.from_dict(tomllib.loads(config.to_toml(cart))).members() == cart.members()


BAD = [
    ("[sweep]\nsamples = 4\nCs = {min = 1.0, max = 0.5}\n", "[sweep] Cs.min"),
    ("[sweep]\nsamples = 4\ntau = {min = 0.0, max = 0.5, log = true}\n", "[sweep] tau.min"),
    ("[sweep]\nsamples = 4\nCs = {min = 0.1, max = 0.5, step = 2}\n", "[sweep] Cs.step"),
    ("[sweep]\nsamples = 0\nCs = {min = 0.1, max = 0.5}\n", "[sweep] samples"),
    ("[sweep]\nCs = {min = 0.1, max = 0.5}\n", "[sweep] Cs"),
    ("[sweep]\nsamples = 4\nCs = [0.1, 0.5]\n", "[sweep] Cs"),
    ("[sweep]\nsamples = 4\nseed = [1, -2]\n", "[sweep] seed"),
    ("[sweep]\nsamples = 4\nmu = {min = 0.0, max = 1.0}\n", "[sweep] mu.min"),
    ("[sweep]\nsamples = 4\nCs = {min = 0.1}\n", "[sweep] Cs"),
    ("[sweep]\nsamples = 4\nroot_seed = -1\n", "[sweep] root_seed"),
    ("[sweep]\nwhat = 4\n", "[sweep] what"),
    ("[dataset]\nresolution = 4\n", "[dataset] resolution"),
    ("[dataset]\nfields = [\"e1\", \"pressure\"]\n", "[dataset] fields"),
    ("[dataset]\nwrite = 1\n", "[dataset] write"),
]


@pytest.mark.parametrize("text,key", BAD)
def test_bad_design_exits_2_naming_the_key(rejects, text, key):
    rejects(text, key)


def test_chunks_are_dealt_strided_and_old_run_directories_keep_theirs(tmp_path, monkeypatch):
    """chunk.plan deals a seed's members to its chunks strided (a sweep in design order spreads
    its costly end over the workers), at most batch_size each, every member once, per seed; the
    pooled plan splits a seed only while the run has fewer chunks than workers, the strided plan
    of older run directories every seed into workers parts; a new run records the layout, and a
    run directory without it (made before) resumes with the contiguous chunks its checkpoints
    belong to."""
    import json
    ms = [dict(member=i, mu=1.0, tau=0.01, Cs=0.1 * i, seed=i // 8) for i in range(11)]
    ids = lambda cs: [[m["member"] for m in c.members] for c in cs]
    assert ids(chunk.plan(ms, 3)) == [[0, 3, 6], [1, 4, 7], [2, 5], [8, 9, 10]]
    assert ids(chunk.plan(ms, 3, layout="contiguous")) == [[0, 1, 2], [3, 4, 5], [6, 7], [8, 9, 10]]
    assert ids(chunk.plan(ms, 16, workers=2)) == [list(range(8)), [8, 9, 10]]          # two seeds, two workers
    assert ids(chunk.plan(ms, 16, workers=3)) == [[0, 2, 4, 6], [1, 3, 5, 7], [8, 9, 10]]
    assert ids(chunk.plan(ms, 16, workers=2, layout="strided")) == [[0, 2, 4, 6], [1, 3, 5, 7], [8, 10], [9]]
    one = [dict(m, seed=0) for m in ms]
    assert ids(chunk.plan(one, 16, workers=2)) == [[0, 2, 4, 6, 8, 10], [1, 3, 5, 7, 9]]
    assert ids(chunk.plan(one[:3], 16, workers=8)) == [[0], [1], [2]]                  # no empty chunk
    with pytest.raises(ValueError, match="layout"):
        chunk.plan(ms, 3, layout="random")
    cfg = config.from_dict({"lattice": {"n": 8, "L": 6.0}, "run": {"C_end": 0.05, "images": False, "batch_size": 2},
                            "sweep": {"Cs": [0.3, 0.4, 0.5, 0.6]}})
    assert ids(chunk.plan(cfg.members(), 2)) != ids(chunk.plan(cfg.members(), 2, layout="contiguous"))
    seen = []
    real = chunk.plan
    monkeypatch.setattr(chunk, "plan", lambda *a: (seen.append(a[3]), real(*a))[1])
    out = rundir.run(cfg, tmp_path / "r")
    files = _files(out)
    man = json.loads((out / "manifest.json").read_text())
    assert man["plan"] == "pooled" and seen == ["pooled"]
    del man["plan"]
    man["status"] = "interrupted"
    (out / "manifest.json").write_text(json.dumps(man))
    rundir.resume(out)                   # as a run made before the key: its chunks again, contiguous
    assert seen == ["pooled", "contiguous"]
    assert _files(out) == files          # the same outputs either way
