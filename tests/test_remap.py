"""Domain remap (pipeline/remap.py, core/remap.c): the paper's Table 1, exactly-once landing,
volume, separations, the matrix finder and bad input."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.geometry import parse_matrix
from pipeline.remap import Remap, check_matrix, find_matrices, hit_test, parse_aspect

TABLE1 = [  # Feng et al. 2011, Table 1: matrix, box [Mpc/h], sides in the paper's (QR column) order
    ([[5, 6, 2], [3, -7, 3], [2, 7, 0]], 533.0, (3285.6, 5840.6, 7.89)),
    ([[3, 1, 0], [2, 1, 0], [0, 2, 1]], 50.0, (180.3, 101.0, 6.87)),
]
IDS = ["MB533", "box50"]


def inside(remap, out):
    L = np.array(remap.sides)
    return np.all((out >= 0) & (out < L), axis=1)


def periodic_distance(a, b, box):
    d = np.abs(a - b) % box
    return np.minimum(d, box - d).max(axis=1)


@pytest.mark.parametrize("M, box, paper", TABLE1, ids=IDS)
def test_table1_sides(M, box, paper):
    r = Remap(M, box)
    # The paper's order is QR (column) order, to its printed precision.
    for got, want in zip(r.qr_sides, paper):
        assert got == pytest.approx(want, abs=0.06 if want > 50 else 0.006)
    # The output axes: the two large sides in the image plane, L1 >= L2 >= L3.
    assert list(r.sides) == sorted(r.qr_sides, reverse=True)
    assert r.extent == (0.0, r.sides[0], 0.0, r.sides[1])
    assert np.prod(r.sides) == pytest.approx(box ** 3, rel=1e-12)


@pytest.mark.parametrize("M", [TABLE1[0][0], TABLE1[1][0], [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                               [[2, -7, 0], [3, 7, 3], [5, -6, 2]], [[1, 1, 0], [0, 1, 0], [0, 0, -1]]])
def test_frame_is_orthonormal_right_handed_and_volume_preserving(M):
    r = Remap(M, 7.0)
    assert np.allclose(r.rotation @ r.rotation.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r.rotation) == pytest.approx(1.0)
    assert np.prod(r.sides) == pytest.approx(343.0, rel=1e-12)
    # rotation @ lattice_matrix = upper triangular R (in QR order) with the sides on the diagonal.
    R = r.rotation[np.argsort(r.perm)] @ r.lattice_matrix
    assert np.allclose(np.tril(R, -1), 0, atol=1e-12)
    assert np.allclose(np.diag(R) * 7.0, r.qr_sides)


@pytest.mark.parametrize("M, box", [t[:2] for t in TABLE1], ids=IDS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_every_random_point_lands_exactly_once(M, box, dtype):
    r = Remap(M, box)
    rng = np.random.default_rng(11)
    x = (rng.random((1_000_000, 3)) * box).astype(dtype)
    x[:1000] -= dtype(box)          # one box outside on either side: taken modulo the box
    x[1000:2000] += dtype(box)
    out, off = r.apply(x, return_offsets=True)
    assert out.dtype == np.float64 and out.shape == x.shape
    assert inside(r, out).all()
    x64 = x.astype(np.float64)
    # Inverse: the cuboid point is the input shifted by a whole number of boxes.
    back = out @ r.rotation - off * box
    assert np.abs(back - x64).max() < 1e-12 * box * 64
    assert periodic_distance(r.inverse(out), x64, box).max() < 1e-12 * box * 64
    # Exactly once: the paper's hit test over every lattice cell finds exactly one image inside,
    # and it is the one the core chose.
    n_ref = 1_000_000 if len(r.cells) < 60 and dtype == np.float64 else 200_000
    ref_out, ref_off, hits = hit_test(r, x64[:n_ref])
    assert np.all(hits == 1)
    assert np.array_equal(ref_off, off[:n_ref])
    assert np.abs(ref_out - out[:n_ref]).max() < 1e-12 * box * 64


def special_points(r, dtype, rng):
    """Points on the faces, edges and corners of the lattice cells and of the cuboid."""
    B = r.box
    values = np.array([0.0, B, -B, B / 2, B / 3, np.nextafter(B, 0), np.nextafter(0, 1)])
    pts = []
    for ncoord in (1, 2, 3):            # faces, edges, corners of the cube's cells
        for _ in range(4000):
            p = rng.random(3) * B
            axes = rng.choice(3, ncoord, replace=False)
            p[axes] = rng.choice(values, ncoord)
            pts.append(p)
    L = np.array(r.qr_sides)
    for ncoord in (1, 2, 3):            # faces, edges, corners of the cuboid (QR frame)
        for _ in range(4000):
            q = rng.random(3) * L
            axes = rng.choice(3, ncoord, replace=False)
            q[axes] = rng.choice([0.0, 1.0], ncoord) * L[axes]
            pts.append(np.mod(r._qt.T @ q, B))
    x = np.array(pts).astype(dtype)
    return x


@pytest.mark.parametrize("M, box", [t[:2] for t in TABLE1], ids=IDS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_faces_edges_corners_land_exactly_once(M, box, dtype):
    r = Remap(M, box)
    x = special_points(r, dtype, np.random.default_rng(5))
    out, off = r.apply(x, return_offsets=True)
    assert inside(r, out).all()
    x64 = x.astype(np.float64)
    assert np.abs(out @ r.rotation - off * box - x64).max() < 1e-12 * box * 64
    # Deterministic: the same input gives the same bits, with any number of threads.
    assert np.array_equal(out, r.apply(x, threads=1))
    assert np.array_equal(out, r.apply(x, threads=2))
    # The corner of all cells is the cuboid's corner (0, 0, 0) or, by rounding, a far face.
    corner = r.apply(np.zeros((1, 3), dtype=dtype))
    assert np.array_equal(corner, np.zeros((1, 3)))


def test_float32_input_equals_its_float64_value():
    r = Remap(TABLE1[0][0], 533.0)
    x = (np.random.default_rng(2).random((10_000, 3)) * 533).astype(np.float32)
    assert np.array_equal(r.apply(x), r.apply(x.astype(np.float64)))


def test_identity_is_exact_and_wraps():
    r = Remap(np.eye(3), 10.0)
    x = np.random.default_rng(3).random((10_000, 3)) * 10
    x[0] = [np.nextafter(10.0, 0), 0.0, 5.0]
    assert np.array_equal(r.apply(x), x)
    assert np.allclose(r.apply(x - 10.0), x, atol=1e-14)
    assert np.allclose(r.apply(x[1:] + 10.0), x[1:], atol=2e-14)


@pytest.mark.parametrize("M, box", [t[:2] for t in TABLE1], ids=IDS)
def test_neighbours_keep_their_separations(M, box):
    r = Remap(M, box)
    rng = np.random.default_rng(7)
    n = 200_000
    x = rng.random((n, 3)) * box
    x[: n // 10] *= 1e-3                # many pairs straddle the cube's faces (periodic wrap)
    delta = rng.normal(size=(n, 3))
    delta *= (0.2 * r.sides[2] * rng.random(n) / np.linalg.norm(delta, axis=1))[:, None]
    a, b = r.apply(x), r.apply(x + delta)
    L = np.array(r.sides)
    margin = np.minimum(a, L - a).min(axis=1)
    clear = margin > np.linalg.norm(delta, axis=1) * (1 + 1e-9)   # pair not straddling the cuboid
    assert clear.sum() > n // 4
    sep = b[clear] - a[clear]
    assert np.abs(sep - delta[clear] @ r.rotation.T).max() < 1e-12 * box * 64
    assert np.allclose(np.linalg.norm(sep, axis=1), np.linalg.norm(delta[clear], axis=1),
                       rtol=0, atol=1e-12 * box * 64)


def test_cells_cover_the_cuboid_and_no_more():
    r = Remap(TABLE1[0][0], 1.0)
    rng = np.random.default_rng(9)
    _, off, hits = hit_test(r, rng.random((200_000, 3)))
    assert np.all(hits == 1)
    used = {tuple(c) for c in off}
    listed = {tuple(c) for c in r.cells}
    assert used <= listed
    # Each listed cell the sample missed still meets the cuboid: some point of an 11^3 grid over
    # the cell lies within half a grid diagonal of it.
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, 11)] * 3, indexing="ij"), -1).reshape(-1, 3)
    L = np.array(r.qr_sides)
    for cell in listed - used:
        q = (g + cell) @ r._qt.T
        dist = np.linalg.norm(np.maximum(np.maximum(-q, q - L), 0), axis=1)
        assert dist.min() <= 0.05 * np.sqrt(3) + 1e-12, cell


# --------------------------------------------------------------------------------- finder

def test_find_matrices_recovers_table1_slab():
    r = Remap(TABLE1[0][0], 1.0)
    best = find_matrices(shape="slab", aspect=r.sides[0] / r.sides[1], thickness=r.sides[2])[0]
    assert best.sides == pytest.approx(r.sides, rel=1e-9)
    assert best.score < 1e-9


@pytest.mark.parametrize("shape, aspect", [("slab", "16:9"), ("slab", 3.0), ("bar", 20)])
def test_find_matrices_candidates_are_valid_and_sorted(shape, aspect):
    cands = find_matrices(shape=shape, aspect=aspect, count=8)
    assert len(cands) == 8
    scores = [c.score for c in cands]
    assert scores == sorted(scores)
    assert len({c.sides for c in cands}) == 8
    for c in cands:
        check_matrix(c.matrix)                    # integer, unimodular
        assert np.abs(c.matrix[:, :2]).max() <= 10
        assert Remap(c.matrix, 1.0).sides == pytest.approx(c.sides, rel=1e-12)
    target = parse_aspect(aspect)
    assert cands[0].aspect == pytest.approx(target, rel=0.3 if shape == "bar" else 0.01)
    if shape == "slab":
        assert cands[0].thickness == pytest.approx(1 / 64, rel=0.3)


def test_find_matrices_bad_requests():
    with pytest.raises(InputError, match="aspect"):
        find_matrices(aspect="9:16")
    with pytest.raises(InputError, match="shape"):
        find_matrices(shape="sphere")
    with pytest.raises(InputError, match="thickness"):
        find_matrices(thickness=2.0)
    with pytest.raises(InputError, match="aspect"):
        find_matrices(aspect="16:x")


# ------------------------------------------------------------------------------ bad input

@pytest.mark.parametrize("M, where", [
    ([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], r"M\[0\]\[1\]"),
    ([[1, 0, 0], [0, 1, 0], [0, 0, np.nan]], r"M\[2\]\[2\]"),
    ([[2, 0, 0], [0, 1, 0], [0, 0, 1]], "determinant"),
    ([[1, 2, 3], [4, 5, 6], [7, 8, 9]], "determinant"),
    ([[1, 0, 0], [0, 1, 0]], "3×3"),
    ("not a matrix", "3×3"),
])
def test_bad_matrices(M, where):
    with pytest.raises(InputError, match=where):
        Remap(M, 1.0)


def test_bad_matrix_text_and_box():
    with pytest.raises(InputError, match="--matrix"):
        parse_matrix("3,1,0;2,1;0,2,1")
    with pytest.raises(InputError, match="determinant"):
        parse_matrix("3,1,0;2,1,0;0,2,2")
    assert parse_matrix("3,1,0; 2,1,0; 0,2,1").tolist() == TABLE1[1][0]
    for box in (0.0, -1.0, np.inf, "x"):
        with pytest.raises(InputError, match="box"):
            Remap(np.eye(3), box)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("value, what", [(np.nan, "not finite"), (np.inf, "not finite"),
                                         (-np.inf, "not finite"), (2.0, "one box outside"),
                                         (-1.0 - 1e-6, "one box outside")])
def test_bad_positions_name_the_index(dtype, value, what):
    r = Remap(TABLE1[1][0], 1.0)
    x = np.random.default_rng(0).random((1000, 3)).astype(dtype)
    x[617, 1] = value
    x[800, 2] = value
    with pytest.raises(InputError, match=rf"positions\[617\].*{what}"):
        r.apply(x)


def test_bad_position_arrays():
    r = Remap(np.eye(3), 1.0)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        r.apply(np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        r.apply(np.zeros(3))
    with pytest.raises(InputError, match="real"):
        r.apply(np.zeros((5, 3), dtype=complex))
    assert r.apply(np.zeros((0, 3))).shape == (0, 3)
    assert r.apply(np.ones((4, 3), dtype=np.int32) * 0).shape == (4, 3)


def test_big_endian_and_strided_input_give_the_same_result():
    r = Remap(TABLE1[0][0], 533.0)
    x = (np.random.default_rng(8).random((5000, 3)) * 533).astype(np.float32)
    want = r.apply(x)
    assert np.array_equal(r.apply(x.astype(">f4")), want)             # big-endian files, memmapped
    assert np.array_equal(r.apply(x.astype(">f8")), want)
    wide = np.zeros((5000, 6), dtype=np.float32)
    wide[:, ::2] = x
    assert np.array_equal(r.apply(wide[:, ::2]), want)                # a strided view


def test_apply_into_a_given_array():
    r = Remap(TABLE1[1][0], 50.0)
    x = np.random.default_rng(6).random((100, 3)) * 50
    buf = np.zeros((300, 3))
    r.apply(x, out=buf[100:200])
    assert np.array_equal(buf[100:200], r.apply(x)) and not buf[:100].any() and not buf[200:].any()
    for bad in (np.zeros((100, 3), np.float32), np.zeros((99, 3)), np.zeros((3, 100)).T):
        with pytest.raises(InputError, match="out"):
            r.apply(x, out=bad)


def test_remap_pickles():
    import pickle
    r = Remap(TABLE1[0][0], 533.0)
    x = np.random.default_rng(1).random((100, 3)) * 533
    want = r.apply(x)
    assert np.array_equal(pickle.loads(pickle.dumps(r)).apply(x), want)
