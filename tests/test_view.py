"""Periodic images, depth fractions and regions (pipeline.view; docs/remap.md).

Mass is conserved exactly for every lattice (identity, the paper's Table 1 slabs, a cuboid whose
line of sight is not the QR order's last axis), images agree with a brute-force lattice search,
and whole-box frames show no border: on synthetic particles and on the real GADGET files of
../shared/data.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.raster import rasterize
from pipeline.geometry import make_view
from pipeline.view import Region, View, depth_fraction, kernel_cdf

MATRICES = [None, "3,1,0;2,1,0;0,2,1", "5,6,2;3,-7,3;2,7,0",
            "3,1,0;1,0,0;0,0,1",      # QR sides (3.16, 0.32, 1): the line of sight is QR axis 2
            "1,1,0;0,0,1;0,1,0"]


def particles(n, box, hmax, seed=1):
    rng = np.random.default_rng(seed)
    return rng.random((n, 3)) * box, rng.uniform(0.01, hmax, n) * box, rng.uniform(0.5, 1.5, n)


def frame_shape(view, nx=160):
    x0, x1, y0, y1 = view.extent
    return max(8, int(round(nx * (y1 - y0) / (x1 - x0)))), nx


def mass_map(view, pos, h, m, shape, images=True, accuracy="default", kernel="cubic"):
    if images:
        d = view.deposits(pos, h, kernel=kernel)
        pos, h, m = d.position, d.take(h), d.masses(m)
    return rasterize(pos[:, 0], pos[:, 1], h, m, shape, view.extent, accuracy=accuracy,
                     kernel=kernel)[0]


# ---------------------------------------------------------------------------------------------
# The kernel's fraction beyond a plane

def test_kernel_cdf_is_the_cores_marginal_cumulative():
    from pipeline import _core
    lib = _core.lib()
    u = np.random.default_rng(2).uniform(-1.2, 1.2, 200)
    want = np.array([lib.gaepsi_kernel_marginal_cdf(float(v)) for v in u])
    assert np.max(np.abs(kernel_cdf(u) - want)) < 1e-6
    assert kernel_cdf([-5, -1, 0, 1, 5]).tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]
    grid = np.linspace(-1, 1, 10001)
    assert np.all(np.diff(kernel_cdf(grid)) >= 0)
    assert np.allclose(kernel_cdf(-grid), 1.0 - kernel_cdf(grid), rtol=0, atol=1e-15)


def test_depth_fractions_of_adjacent_slabs_add_up():
    z = np.random.default_rng(3).uniform(-1, 3, 1000)
    h = np.full_like(z, 0.7)
    total = depth_fraction(z, h, -0.2, 0.4) + depth_fraction(z, h, 0.4, 1.1)
    assert np.allclose(total, depth_fraction(z, h, -0.2, 1.1), atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Periodic images

def brute_force_images(view, pos, h, reach=10):
    """Every (particle, lattice shift) whose kernel's bounding box meets the cuboid, by trying
    every lattice vector with coefficients in [-reach, reach]³."""
    L = np.array(view.remap.sides)
    grid = np.array([[a, b, c] for a in range(-reach, reach + 1) for b in range(-reach, reach + 1)
                     for c in range(-reach, reach + 1)])
    shifts = grid @ view.lattice.T
    found = set()
    for i, (p, r) in enumerate(zip(pos, h)):
        q = p + shifts
        ok = np.all((q > -r) & (q < L + r), axis=1)
        found |= {(i, tuple(np.round(v, 9))) for v in q[ok]}
    return found


@pytest.mark.parametrize("matrix", MATRICES)
def test_images_are_every_lattice_image_that_reaches_the_cuboid(matrix):
    view = make_view(10.0, matrix=matrix)
    pos, h, _ = particles(300, 10.0, 0.04)      # up to 4 slab thicknesses of the MassiveBlack slab
    pos = view.apply(pos)
    src, _, position = view._images(pos, h, np.ones(len(h), bool))
    got = {(int(i), tuple(np.round(v, 9))) for i, v in zip(src, position)}
    assert got == brute_force_images(view, pos, h)


@pytest.mark.parametrize("matrix", MATRICES)
def test_images_conserve_mass_exactly_for_any_lattice(matrix):
    view = make_view(100.0, matrix=matrix)
    pos, h, m = particles(1500, 100.0, 0.12)
    pos = view.apply(pos)
    shape = frame_shape(view)
    with_images = mass_map(view, pos, h, m, shape).sum() / m.sum() - 1
    without = mass_map(view, pos, h, m, shape, images=False).sum() / m.sum() - 1
    assert abs(with_images) < 1e-9
    assert abs(without) > 1e-3          # the test can fail: kernels do cross the faces


@pytest.mark.parametrize("kernel", ["quintic", "wendland2"])
def test_other_kernels_conserve_mass_on_a_slab(kernel):
    """The depth fractions are the frame's kernel's (core/kernel.h, kernel_marginal_cdf_of)."""
    view = make_view(100.0, matrix="3,1,0;2,1,0;0,2,1")
    pos, h, m = particles(1000, 100.0, 0.1, seed=11)
    pos = view.apply(pos)
    mm = mass_map(view, pos, h, m, frame_shape(view), kernel=kernel)
    assert abs(mm.sum() / m.sum() - 1) < 1e-9
    assert not np.allclose(kernel_cdf(np.linspace(-1, 1, 9), kernel), kernel_cdf(np.linspace(-1, 1, 9)))


def test_identity_images_are_in_plane_and_whole_columns():
    view = make_view(10.0)
    assert view.column
    pos, h, _ = particles(2000, 10.0, 0.2)
    pos = view.apply(pos)
    d = view.deposits(pos, h)
    assert np.all(d.weight == 1.0) and d.images > 0
    # an image differs from its particle in x or y, never in z
    assert np.array_equal(d.position[:, 2], pos[d.source, 2])
    moved = np.any(d.position[:, :2] != pos[d.source, :2], axis=1)
    assert np.array_equal(moved, d.slot > 0)


def test_slab_z_images_split_the_mass_by_the_kernel_beyond_the_face():
    view = make_view(50.0, matrix="3,1,0;2,1,0;0,2,1")
    assert not view.column
    L3 = view.remap.sides[2]
    pos = np.array([[90.0, 50.0, 0.1 * L3]])
    h = np.array([0.5 * L3])
    d = view.deposits(pos, h)
    own = d.weight[d.slot == 0][0]
    assert own == pytest.approx(depth_fraction(0.1 * L3, 0.5 * L3, 0, L3))
    assert 0.5 < own < 1.0
    # the images below the z = 0 face are the particle shifted by a lattice vector with z = +L3
    # (one, or more where that lands near an in-plane face); one weight per depth adds up to 1
    layers = {round(float(z), 9): w for z, w in zip(d.position[:, 2], d.weight)}
    assert sorted(layers) == [round(pos[0, 2], 9), round(pos[0, 2] + L3, 9)]
    assert sum(layers.values()) == pytest.approx(1.0, abs=1e-15)


def test_order_is_the_same_whatever_the_split_of_the_particles():
    """Huge mode computes deposits file by file with global indices; sorting the pieces by key
    gives the single-process order (docs/remap.md)."""
    view = make_view(20.0, matrix="3,1,0;2,1,0;0,2,1")
    pos, h, _ = particles(900, 20.0, 0.1)
    pos = view.apply(pos)
    whole = view.deposits(pos, h)
    parts = [view.deposits(pos[a:b], h[a:b], index=np.arange(a, b), total=900)
             for a, b in ((600, 900), (0, 250), (250, 600))]
    key = np.concatenate([p.key for p in parts])
    position = np.concatenate([p.position for p in parts])
    order = np.argsort(key, kind="stable")
    assert np.array_equal(key[order], whole.key)
    assert np.array_equal(position[order], whole.position)


def test_no_border_and_periodic_consistency():
    """A whole-box frame is the same image whatever the origin: rolled by half the box, the
    edge columns land in the interior and match."""
    box, k = 10.0, 20
    rng = np.random.default_rng(5)        # a jittered grid: a nearly uniform gas, h 2.5 spacings
    grid = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos0 = (grid + 0.5 + rng.uniform(-0.3, 0.3, grid.shape)) * (box / k)
    h = np.full(len(pos0), 2.5 * box / k)
    m = np.ones(len(pos0))
    shape = (128, 128)
    maps = []
    for centre in ((5.0, 5.0, 5.0), (0.0, 0.0, 5.0)):
        view = make_view(box, region=Region(center=centre))
        maps.append(mass_map(view, view.apply(pos0), h, m, shape))
    rolled = np.roll(maps[1], (64, 64), axis=(0, 1))
    # to the raster's accuracy (its per-particle renormalisation differs for a kernel that is
    # whole and one split by a face: docs/accuracy.md); a border would be tens of per cent
    assert np.max(np.abs(maps[0] - rolled)) < 1e-3 * maps[0].mean()
    for images in (True, False):
        view = make_view(box)
        mm = mass_map(view, view.apply(pos0), h, m, shape, images=images)
        edge = np.concatenate([mm[:, :2].ravel(), mm[:, -2:].ravel()]).mean()
        ratio = edge / mm[:, 16:-16].mean()
        assert (0.9 < ratio < 1.1) if images else ratio < 0.8


# ---------------------------------------------------------------------------------------------
# Regions

def test_region_parsing_and_errors():
    assert Region.parse({"center": [1, 2, 3], "radius": 2}).size == (4.0, 4.0, 4.0)
    assert Region.from_cli("1,2,3", "5").size == (5.0, 5.0, 5.0)
    assert Region.from_cli() is None
    for bad, where in (({"center": [1, 2]}, "region.center"),
                       ({"size": [1, -2, 3]}, "region.size[1]"),
                       ({"center": [0, 0, 0], "size": [1, 1, 1], "radius": 1}, "region"),
                       ({"centre": [0, 0, 0]}, "region"),
                       ([1, 2, 3], "region")):
        with pytest.raises(InputError) as err:
            Region.parse(bad)
        assert err.value.where == where
    with pytest.raises(InputError, match="exceeds the cuboid"):
        make_view(10.0, region=Region(size=(11.0, 1.0, 1.0)))
    with pytest.raises(InputError, match="--center"):
        Region.from_cli("1,2", None)


def test_region_centred_on_zero_renders_a_centred_box_whole():
    """Coordinates in [-L/2, L/2) (a zoom convention): a region centred on 0 puts the origin in
    the middle of the frame instead of splitting the blob into four corners."""
    box = 10.0
    rng = np.random.default_rng(7)
    pos = rng.normal(0.0, 0.6, (3000, 3))
    h = np.full(3000, 0.3)
    m = np.ones(3000)
    view = make_view(box, region=Region(center=(0.0, 0.0, 0.0)))
    mm = mass_map(view, view.apply(pos), h, m, (64, 64))
    assert mm[28:36, 28:36].mean() > 100 * mm[:4, :4].mean()
    plain = make_view(box)
    corners = mass_map(plain, plain.apply(pos), h, m, (64, 64))
    assert corners[:4, :4].mean() > 100 * corners[28:36, 28:36].mean()


def test_a_sub_region_holds_the_mass_inside_it():
    """Depth halves add up to the whole depth, with or without a remap (z faces of a region
    take the depth fraction, in-plane faces the raster's clipping)."""
    box = 10.0
    pos0, h, m = particles(3000, box, 0.1, seed=8)
    for matrix in (None, "3,1,0;2,1,0;0,2,1"):
        full = make_view(box, matrix=matrix)
        L = np.array(full.remap.sides)
        shape = frame_shape(full)
        whole = mass_map(full, full.apply(pos0), h, m, shape)
        centre = full.remap.inverse(L[None, :] / 2)[0]
        halves = []
        for dz in (-L[2] / 4, L[2] / 4):
            c = centre + full.remap.rotation[2] * dz
            view = make_view(box, matrix=matrix, region=Region(center=c, size=(L[0], L[1], L[2] / 2)))
            halves.append(mass_map(view, view.apply(pos0), h, m, shape))
        assert np.allclose(halves[0] + halves[1], whole, rtol=1e-6, atol=1e-9 * whole.max())


def test_non_periodic_frame_encloses_every_kernel():
    rng = np.random.default_rng(9)
    pos = rng.normal(0.0, 5.0, (2000, 3))
    h = rng.uniform(0.2, 2.0, 2000)
    m = rng.uniform(0.5, 1.5, 2000)
    from pipeline.geometry import kernel_bounds
    view = make_view(0.0, periodic=False, bounds=kernel_bounds([(pos, h)]), shape=(90, 160))
    (x0, x1), (y0, y1), _ = view.frame_box
    assert (x1 - x0) / 160 == pytest.approx((y1 - y0) / 90)     # square pixels
    mm = mass_map(view, view.apply(pos), h, m, (90, 160))
    assert mm.sum() == pytest.approx(m.sum(), rel=1e-9)
    with pytest.raises(InputError, match="periodic"):
        make_view(0.0, periodic=False, matrix="3,1,0;2,1,0;0,2,1", bounds=kernel_bounds([(pos, h)]))
    given = make_view(0.0, periodic=False, region=Region(center=(1, 2, 3), size=(4, 4, 4)))
    assert given.frame_box == ((-1.0, 3.0), (0.0, 4.0), (1.0, 5.0))


def test_view_meta_round_trip():
    view = make_view(10.0, matrix="3,1,0;2,1,0;0,2,1", region=Region(center=(1, 2, 3), size=(5, 4, 0.5)))
    again = View.from_meta(view.meta())
    assert again.frame_box == view.frame_box and np.array_equal(again.shift, view.shift)
    pos, h, _ = particles(500, 10.0, 0.05)
    a, b = view.deposits(view.apply(pos), h), again.deposits(again.apply(pos), h)
    assert np.array_equal(a.key, b.key) and np.array_equal(a.position, b.position)


# ---------------------------------------------------------------------------------------------
# The real GADGET files

@pytest.fixture(scope="module")
def lcdm(shared_data):
    """The Gadget-2 ΛCDM ICs (32³ gas, z = 10; header BoxSize 0, the run's box 50000 kpc/h),
    read through render's frame (smoothing lengths computed by the reader)."""
    from pipeline.frame import open_frame, read_particles
    from pipeline.scene import from_dict
    scene = from_dict({"name": "gas", "layers": [{"name": "gas", "kind": "sph", "species": "gas"}]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fr = open_frame(shared_data / "lcdm_gas_littleendian.dat", scene, (1, 1), box=50000.0)
        gas = read_particles(fr.snap, scene, fr.view, fr.empty)[0]
    return fr.snap, scene, gas


@pytest.mark.parametrize("matrix", [None, "3,1,0;2,1,0;0,2,1"])
def test_real_gadget_whole_box_keeps_the_mass_and_shows_no_border(lcdm, matrix):
    snap, scene, gas = lcdm
    view = make_view(50000.0, matrix=matrix)
    pos = view.apply(snap.read(0, "Coordinates"))
    h, m = gas["SmoothingLength"], np.asarray(gas["Masses"], np.float64)
    shape = frame_shape(view, nx=256)
    ratios = {}
    for images in (False, True):
        mm = mass_map(view, pos, h, m, shape, images=images)
        edge = np.concatenate([mm[:, :2].ravel(), mm[:, -2:].ravel(),
                               mm[:2, :].ravel(), mm[-2:, :].ravel()]).mean()
        ratios[images] = (mm.sum() / m.sum() - 1, edge / mm[16:-16, 16:-16].mean())
    assert abs(ratios[True][0]) < 1e-6 and abs(ratios[False][0]) > 5e-3
    assert 0.95 < ratios[True][1] < 1.05 and ratios[False][1] < 0.85


def test_real_gadget_format2_centred_box(shared_data):
    """gadget2_format2_gas.dat: a gas disc in [-10, 10)³ with stored HSML (header BoxSize 0).
    As a periodic box of side 20 centred on 0 it renders whole, with its mass to 1e-6, and the
    same frame rolled by half a box matches at the (former) edges."""
    from pipeline.frame import open_frame, raster_maps, read_particles
    from pipeline.scene import from_dict
    scene = from_dict({"name": "gas", "layers": [{"name": "gas", "kind": "sph", "species": "gas"}]})
    path = shared_data / "gadget2_format2_gas.dat"
    shape = (128, 128)
    maps = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for centre in ((0.0, 0.0, 0.0), (10.0, 10.0, 0.0)):
            fr = open_frame(path, scene, shape, box=20.0, region=Region(center=centre))
            gas = read_particles(fr.snap, scene, fr.view, fr.empty)
            maps[centre] = raster_maps(scene, gas, shape, fr.extent, view=fr.view)[0][0]
            total = np.asarray(gas[0]["Masses"], np.float64).sum()
            assert maps[centre].sum() == pytest.approx(total, rel=1e-6)
    centred, corners = maps[(0.0, 0.0, 0.0)], maps[(10.0, 10.0, 0.0)]
    assert centred[56:72, 56:72].mean() > 5 * centred[:8, :8].mean()      # the disc is whole
    assert np.max(np.abs(np.roll(corners, (64, 64), axis=(0, 1)) - centred)) < 1e-3 * centred.mean()


def _open_or_skip(path):
    """The snapshot, or a skip naming the reader that has not landed yet (issue 12, items 1-2:
    SWIFT and AREPO layouts belong to the readers' work)."""
    from pipeline import snapshot
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return snapshot.open(path)
        except InputError as err:
            pytest.skip(f"this checkout's reader does not open {path.name} yet ({err})")


@pytest.mark.parametrize("matrix", [None, "3,1,0;2,1,0;0,2,1"])
def test_real_arepo_zoom_whole_box_and_halo_region(shared_data, matrix):
    """arepo_auriga_cosmo.hdf5: a zoom whose gas cells sit within 0.3 Mpc/h of one point of a
    67.77 Mpc/h box. The whole box and a region around the halo keep the gas mass to 1e-6."""
    from pipeline.frame import open_frame, raster_maps, read_particles
    from pipeline.scene import from_dict
    path = shared_data / "arepo_auriga_cosmo.hdf5"
    _open_or_skip(path)
    scene = from_dict({"name": "gas", "layers": [{"name": "gas", "kind": "sph", "species": "gas"}]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for region in (None, Region(center=(32.99, 32.77, 35.98), size=(0.6, 0.6, 0.6))):
            fr = open_frame(path, scene, (128, 128), matrix, region=region)
            gas = read_particles(fr.snap, scene, fr.view, fr.empty)
            mm = raster_maps(scene, gas, (128, 128), fr.extent, view=fr.view, kernel=fr.kernel)[0][0]
            total = np.asarray(gas[0]["Masses"], np.float64).sum()
            assert mm.sum() == pytest.approx(total, rel=1e-6)
            if region is not None:      # the halo fills the region's middle
                assert mm[48:80, 48:80].sum() > 0.5 * total


def test_real_swift_isolated_galaxy_is_framed_around_its_particles(shared_data, tmp_path, capsys):
    """swift_mw_galaxy.hdf5: an isolated galaxy (BoxSize 1500 but not periodic): no images, the
    frame encloses every gas kernel, the mass is whole; massiveblack renders it (no SFR: its
    optional layer is skipped; no black holes: drawn empty)."""
    from pipeline import cli
    from pipeline.frame import open_frame, raster_maps, read_particles
    from pipeline.scene import from_dict
    path = shared_data / "swift_mw_galaxy.hdf5"
    snap = _open_or_skip(path)
    if getattr(snap, "periodic", None) is not False:
        pytest.skip("this checkout's reader does not say the SWIFT galaxy is not periodic yet")
    scene = from_dict({"name": "gas", "layers": [{"name": "gas", "kind": "sph", "species": "gas"}]})
    fr = open_frame(path, scene, (128, 128))
    assert not fr.view.periodic
    gas = read_particles(fr.snap, scene, fr.view, fr.empty)
    mm = raster_maps(scene, gas, (128, 128), fr.extent, view=fr.view, kernel=fr.kernel)[0][0]
    assert mm.sum() == pytest.approx(np.asarray(gas[0]["Masses"], np.float64).sum(), rel=1e-9)
    assert cli.main(["render", str(path), "--scene", "massiveblack", "--shape", "64x64",
                     "--out", str(tmp_path / "mw.png")]) == 0
    assert "optional layer 'sfr' skipped" in capsys.readouterr().err
