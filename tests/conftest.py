import os
import pytest
import torch

# the machine has 2 cores and the tests are small: one thread avoids oversubscription
torch.set_num_threads(int(os.environ.get("TORCHCRACK_TEST_THREADS", "1")))


@pytest.fixture(scope="session")
def small_lattice():
    from torchcrack import make_lattice
    return make_lattice("random", 12, 6.0, 0.5, 3)


@pytest.fixture
def rejects(tmp_path, capsys):
    """``rejects(text, key)``: ``torchcrack run`` of config ``text`` exits 2 with one line naming
    ``key`` and writes no run directory (the contract of every bad config)."""
    from torchcrack.cli import main

    def check(text: str, key: str) -> None:
        p, out = tmp_path / "bad.toml", tmp_path / "out"
        p.write_text(text)
        assert main(["run", str(p), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()

    return check


@pytest.fixture(scope="session")
def sweep(tmp_path_factory):
    """The uninterrupted run of resume_sweep.SWEEP, made once per session for every test that
    compares a killed or signalled run with it: (root holding c.toml, its run directory)."""
    from resume_sweep import SWEEP
    from torchcrack.cli import main
    root = tmp_path_factory.mktemp("sweep")
    (root / "c.toml").write_text(SWEEP)
    out = root / "whole"
    assert main(["run", str(root / "c.toml"), "--out", str(out), "--quiet"]) == 0
    return root, out
