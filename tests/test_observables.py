import numpy as np
import pytest

from torchcrack import make_lattice
from torchcrack.data.observables import cells, triangle_adjacency


def test_intact_layer_is_one_cell_of_full_area():
    lat = make_lattice("random", 15, 5.0, 0.5, 1)
    st = cells(lat, np.zeros(lat.n_triangles, bool))
    assert st.n_cells == 1 and st.areas[0] == pytest.approx(lat.tri_area.sum(), rel=1e-12)
    assert st.crack_length == 0.0


def test_a_straight_cut_splits_the_regular_lattice_in_two():
    lat = make_lattice("regular", 12, 6.0)
    centre = lat.points[lat.triangles].mean(1)
    # every triangle touching the vertical line x = 3 is broken: two cells, left and right
    p = lat.points[lat.triangles][..., 0]
    broken = (p.min(1) < 3.0) & (p.max(1) > 3.0)
    st = cells(lat, broken)
    assert st.n_cells == 2
    assert st.areas.sum() == pytest.approx(lat.tri_area[~broken].sum(), rel=1e-12)
    left = st.labels[(centre[:, 0] < 2.5) & ~broken]
    assert len(set(left.tolist())) == 1
    # crack length: both sides of the cut, each about the layer's height
    height = lat.points[:, 1].max() - lat.points[:, 1].min()
    assert st.crack_length == pytest.approx(2 * height, rel=0.25)


def test_adjacency_counts_interior_edges():
    lat = make_lattice("random", 10, 3.0, 0.5, 0)
    t1, t2, _ = triangle_adjacency(lat.triangles)
    # Euler for a disc: E = V + F - 1; interior edges = (3F - boundary)/2
    E = lat.n_sites + lat.n_triangles - 1
    boundary = 2 * E - 3 * lat.n_triangles
    assert len(t1) == E - boundary
