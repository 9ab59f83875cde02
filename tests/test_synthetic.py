"""The synthetic universe: cosmology, the initial field, the gas model, stars/BHs, what is simulated."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pipeline import synthetic as syn
from pipeline.errors import InputError

ALL = {0: list(syn.FIELDS[0]), 4: list(syn.FIELDS[4]), 5: list(syn.FIELDS[5]), 1: list(syn.FIELDS[1])}


@pytest.fixture(scope="module")
def uni():
    return syn.Universe(n=24, box=25000.0, seed=3)


# --- background and linear theory -----------------------------------------------------------

def test_growth_matches_ode_and_growth_rate():
    cosmo = syn.Cosmology()

    def rhs(lna, y):  # D'' + (2 + dlnE/dlna) D' = 1.5 Ωm(a) D, in ln a
        a = np.exp(lna)
        e2 = cosmo.Omega0 / a**3 + cosmo.OmegaLambda
        om = cosmo.Omega0 / a**3 / e2
        return [y[1], -(2.0 - 1.5 * om) * y[1] + 1.5 * om * y[0]]

    a0 = 1e-3
    sol = solve_ivp(rhs, [np.log(a0), 0.0], [a0, a0], rtol=1e-10, atol=1e-14, dense_output=True)
    for a in (0.1, 0.25, 0.5, 0.8):
        d_ode = sol.sol(np.log(a))[0] / sol.sol(0.0)[0]
        f_ode = sol.sol(np.log(a))[1] / sol.sol(np.log(a))[0]
        assert cosmo.growth(a)[0] == pytest.approx(d_ode, rel=2e-4)
        assert cosmo.growth_rate(a)[0] == pytest.approx(f_ode, rel=2e-3)
    assert cosmo.growth(1.0)[0] == pytest.approx(1.0)


def test_age_matches_flat_lcdm_closed_form():
    cosmo = syn.Cosmology()
    a = np.array([0.1, 0.5, 1.0])
    h0_gyr = 100 * cosmo.HubbleParam / 977.792
    exact = 2 / (3 * h0_gyr * np.sqrt(cosmo.OmegaLambda)) * np.arcsinh(
        np.sqrt(cosmo.OmegaLambda / cosmo.Omega0) * a**1.5)
    assert np.allclose(cosmo.age_gyr(a), exact, rtol=1e-4)


def test_power_spectrum_shape_and_normalisation():
    cosmo = syn.Cosmology()
    k = np.geomspace(1e-4, 10, 200)
    t = cosmo.transfer(k)
    assert t[0] == pytest.approx(1.0, abs=1e-3) and np.all(np.diff(t) < 0)
    assert cosmo.sigma(8.0) == pytest.approx(cosmo.sigma8, rel=1e-6)
    assert cosmo.sigma(4.0) > cosmo.sigma(8.0) > cosmo.sigma(16.0)
    p = cosmo.power(k)
    peak = k[np.argmax(p)]
    assert 0.01 < peak < 0.03          # ΛCDM turnover at k_eq ~ 0.015–0.02 h/Mpc
    # well below the turnover P ∝ k^n_s
    assert np.log(p[5] / p[0]) / np.log(k[5] / k[0]) == pytest.approx(cosmo.n_s, abs=0.02)


def test_measured_power_of_generated_field_follows_input():
    n, box = 32, 100000.0
    cosmo = syn.Cosmology()
    delta_k = syn.gaussian_field(n, box, seed=11, cosmology=cosmo)
    k, p, modes = syn.measure_power(delta_k, n, box)
    # the same shells of the input spectrum, from a field with exactly |δ_k|² = P n⁶/V on the
    # modes the generator fills (it leaves the Nyquist planes empty)
    ix, iy, iz, kf = syn.wavenumbers(n, box)
    kmag = np.sqrt(ix * ix + iy * iy + iz * iz) * kf * 1e3
    filled = np.abs(syn.mode_amplitudes(n, seed=11)) > 0
    exact = np.sqrt(cosmo.power(kmag) * n**6 / (box / 1e3) ** 3) * filled
    _, p_in, _ = syn.measure_power(exact, n, box)
    filled_shells = p_in > 0                             # shells of Nyquist modes only are empty
    assert np.all(p[~filled_shells] == 0)
    p, p_in, modes = p[filled_shells], p_in[filled_shells], modes[filled_shells]
    ratio = p / p_in
    good = modes >= 50
    assert good.sum() >= 10
    # each shell within 4σ of cosmic variance (M modes → M/2 independent complex amplitudes)
    assert np.all(np.abs(ratio[good] - 1) < 4 * np.sqrt(2 / modes[good]))
    assert np.average(ratio[good], weights=modes[good]) == pytest.approx(1.0, abs=0.03)
    # and the field is real and zero-mean in real space
    field = np.fft.irfftn(delta_k, s=(n, n, n), axes=(0, 1, 2))
    assert abs(field.mean()) < 1e-12


def test_smallest_eigenvalue_matches_lapack():
    rng = np.random.default_rng(0)
    m = rng.standard_normal((2000, 3, 3))
    m = m + m.transpose(0, 2, 1)
    m[:5] = np.eye(3) * 0.7                     # degenerate: all three equal
    m[5:10] = np.diag([1.0, 1.0, -2.0])         # two equal
    got = syn.smallest_eigenvalue(m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], m[:, 0, 1], m[:, 0, 2], m[:, 1, 2])
    assert np.allclose(got, np.linalg.eigvalsh(m)[:, 0], atol=1e-9)


def test_modes_are_hermitian_and_independent_of_the_grid_size():
    g16, g32 = syn.mode_amplitudes(16, seed=9), syn.mode_amplitudes(32, seed=9)
    assert np.allclose(np.fft.rfftn(np.fft.irfftn(g32, s=(32,) * 3, axes=(0, 1, 2))), g32)  # Hermitian
    k = np.mod(np.fft.fftfreq(16, 1 / 16).astype(int), 32)
    common = g32[np.ix_(k, k, np.arange(9))]
    live = np.abs(g16) > 0                                # Nyquist and k = 0 are zero
    assert live.sum() > 0.7 * g16.size and np.array_equal(common[live], g16[live])
    power = np.abs(g32[np.abs(g32) > 0]) ** 2
    assert power.mean() == pytest.approx(1.0, abs=0.02)   # unit complex Gaussian, exponential |g|²
    assert np.mean(power > 1.0) == pytest.approx(np.exp(-1.0), abs=0.01)
    assert not np.allclose(syn.mode_amplitudes(16, seed=10)[live], g16[live])
    # so a coarse and a fine run of one seed show the same large-scale structure
    cosmo = syn.Cosmology()
    coarse = syn.gaussian_field(16, 25000.0, 9, cosmo) / 16**3
    fine = syn.gaussian_field(32, 25000.0, 9, cosmo)[np.ix_(k, k, np.arange(9))] / 32**3
    assert np.allclose(coarse[live], fine[live])


def test_displacement_divergence_is_minus_delta():
    n, box = 16, 25000.0
    delta_k = syn.gaussian_field(n, box, seed=2, cosmology=syn.Cosmology())
    psi = syn.displacement(delta_k, n, box).T.reshape(3, n, n, n)
    ix, iy, iz, kf = syn.wavenumbers(n, box)
    div = sum(1j * c * kf * np.fft.rfftn(psi[i]) for i, c in enumerate((ix, iy, iz)))
    inner = (np.abs(ix) < n // 2) & (np.abs(iy) < n // 2) & (np.abs(iz) < n // 2)
    inner = np.broadcast_to(inner, div.shape)
    assert np.allclose(div[inner], -delta_k[inner], atol=1e-9 * np.abs(delta_k).max())


# --- the particles ----------------------------------------------------------------------------

def test_positions_in_box_and_mass_conserved(uni):
    a_values = uni.times(5, 3.0, 0.0)
    totals = []
    for a in a_values:
        parts, header = uni.snapshot(a, ALL)
        for ptype, blocks in parts.items():
            x = blocks["Coordinates"]
            assert x.dtype == np.float32 and np.all(x >= 0) and np.all(x < np.float32(uni.box))
        total = sum(float(parts[t]["Masses"].astype(np.float64).sum()) for t in (0, 4, 5))
        total += header["MassTable"][1] * len(parts[1]["ParticleIDs"])
        totals.append(total)
        assert header["Time"] == pytest.approx(a) and header["Redshift"] == pytest.approx(1 / a - 1)
    cosmo = uni.cosmology
    expected = cosmo.rho_crit() * cosmo.Omega0 * uni.box**3
    assert np.allclose(totals, expected, rtol=1e-5)


def test_clustering_grows_with_time(uni):
    variances = []
    for a in uni.times(6, 4.0, 0.0):
        parts, _ = uni.snapshot(a, {0: ["Density"]})
        mesh = syn.cic_mesh(parts[0]["Coordinates"].astype(np.float64), np.ones(uni.npart),
                            uni.n // 2, uni.box)
        variances.append(np.var(mesh / mesh.mean()))
    assert np.all(np.diff(variances) > 0), variances


def test_smoothing_length_matches_density_by_gadget_definition(uni):
    parts, _ = uni.snapshot(0.6, {0: ["SmoothingLength", "Density"]})
    g = parts[0]
    lhs = 4 * np.pi / 3 * g["SmoothingLength"].astype(np.float64) ** 3 * g["Density"]
    assert np.allclose(lhs, uni.physics.n_ngb * g["Masses"], rtol=1e-5)
    # the mesh conserves mass: ∫ρ dV equals the gas mass
    x = g["Coordinates"].astype(np.float64)
    m = g["Masses"].astype(np.float64)
    mesh = syn.cic_mesh(x, m, uni.n, uni.box)
    assert mesh.sum() * (uni.box / uni.n) ** 3 == pytest.approx(m.sum(), rel=1e-10)


def test_temperature_neutral_fraction_sfr_monotone_in_density():
    phys, cosmo = syn.Physics(), syn.Cosmology()
    a = 0.5
    growth = cosmo.growth(a)[0]
    delta = np.geomspace(0.05, 1e3, 400)
    t = syn.temperature(delta, a, phys, growth)
    assert np.all(np.diff(t) > 0) and t[0] >= 0.5 * phys.T0 * 0.05 ** (phys.gamma_igm - 1)
    assert t.max() <= phys.T_max
    # photo-ionisation equilibrium: x_HI falls with T at fixed n_H, rises with n_H at fixed T
    n_h = np.geomspace(1e-7, 1e-1, 50)
    for temp in (1e4, 1e5):
        x, ne = syn.ionisation(n_h, temp, phys.uvb_rate)
        assert np.all(np.diff(x) > 0) and np.all((x > 0) & (x < 1))
        assert np.allclose(ne, (1 - x) * (1 + 2 * syn.Y_HE))
    temps = np.geomspace(1e4, 1e7, 50)
    x, _ = syn.ionisation(1e-4, temps, phys.uvb_rate)
    assert np.all(np.diff(x) < 0)
    # the equilibrium equation holds
    x, ne = syn.ionisation(1e-3, 2e4, phys.uvb_rate)
    alpha = 8.4e-11 / np.sqrt(2e4) * (20.0) ** -0.2 / (1 + 0.02**0.7)
    gamma_c = 5.85e-11 * np.sqrt(2e4) * np.exp(-157809.1 / 2e4) / (1 + np.sqrt(0.2))
    n_e = ne * 1e-3
    assert x * (phys.uvb_rate + gamma_c * n_e) == pytest.approx(alpha * n_e * (1 - x), rel=1e-8)
    # no UV background (before reionisation): cold gas is neutral
    x, _ = syn.ionisation(1e-4, 100.0, 0.0)
    assert x == pytest.approx(1.0, abs=1e-6)
    # SFR: zero below the threshold, rising as Δ^½ per unit mass above it
    sfr = syn.star_formation_rate(np.ones_like(delta), delta, phys, cosmo.HubbleParam)
    assert np.all(sfr[delta < phys.delta_sf] == 0)
    above = delta >= phys.delta_sf
    assert np.all(np.diff(sfr[above]) > 0)
    assert np.allclose(sfr[above] / np.sqrt(delta[above]), sfr[above][0] / np.sqrt(delta[above][0]))


def test_gas_fields_follow_the_model_in_a_snapshot(uni):
    parts, _ = uni.snapshot(0.8, {0: ["Temperature", "NeutralHydrogenAbundance", "StarFormationRate",
                                      "Density", "Metallicity"]})
    g = parts[0]
    order = np.argsort(g["Density"])
    assert np.all(np.diff(g["Metallicity"][order]) >= 0)
    # the reader's temperature (u, n_e → T) recovers the model's T(Δ)
    from pipeline.snapshot import derived
    t_read = derived.temperature(g["InternalEnergy"], g["ElectronAbundance"])
    t_model = syn.temperature(g["Density"] / uni.rho_gas_mean, 0.8, uni.physics, uni.cosmology.growth(0.8)[0])
    assert np.allclose(t_read, t_model, rtol=1e-4)
    sf = g["StarFormationRate"] > 0
    assert sf.any() and not sf.all()
    assert g["Density"][sf].min() >= g["Density"][~sf].max() * (1 - 1e-5)


def test_stars_and_black_holes_late_in_dense_regions_with_stable_ids(uni):
    times = uni.times(6, 5.0, 0.0)
    seen_stars, seen_bh, bh_mass = {}, {}, {}
    counts = []
    for a in times:
        parts, _ = uni.snapshot(a, {0: ["Density"], 4: ["StellarFormationTime", "Metallicity"],
                                    5: ["BH_Mass"]})
        s, b, g = parts[4], parts[5], parts[0]
        counts.append((len(s["ParticleIDs"]), len(b["ParticleIDs"])))
        assert np.all(s["StellarFormationTime"] <= a * (1 + 1e-6))
        for i, t in zip(s["ParticleIDs"], s["StellarFormationTime"]):
            assert seen_stars.setdefault(int(i), float(t)) == pytest.approx(float(t))
        for i, m in zip(b["ParticleIDs"], b["BH_Mass"]):
            assert m >= bh_mass.get(int(i), 0.0) and m <= b["Masses"][0] * (1 + 1e-6)
            bh_mass[int(i)] = float(m)
            seen_bh[int(i)] = True
        if len(s["ParticleIDs"]) > 10:  # stars sit where the gas is dense
            parent = s["ParticleIDs"].astype(np.int64) - 2 * uni.npart - 1
            assert np.median(g["Density"][parent]) > 3 * np.median(g["Density"])
    stars, bhs = np.array(counts).T
    assert stars[0] == 0 and bhs[0] == 0                 # none at z = 5
    assert np.all(np.diff(stars) >= 0) and np.all(np.diff(bhs) >= 0)
    assert stars[-1] > 20 and bhs[-1] >= 1 and bhs[-1] < stars[-1]
    ids = np.array(list(seen_stars))
    assert ids.min() > 2 * uni.npart and ids.max() <= 3 * uni.npart
    assert min(seen_bh) > 3 * uni.npart


def test_velocities_follow_linear_theory(uni):
    a = 0.5
    parts, _ = uni.snapshot(a, {0: ["Velocities"]})
    later, _ = uni.snapshot(a * 1.001, {0: []})
    earlier, _ = uni.snapshot(a / 1.001, {0: []})
    dx = later[0]["Coordinates"].astype(np.float64) - earlier[0]["Coordinates"].astype(np.float64)
    dx = (dx + uni.box / 2) % uni.box - uni.box / 2
    cosmo = uni.cosmology
    # v_pec = a dx/dt = a · (dx/da) · a H, and the snapshot stores v_pec / sqrt(a)
    dt_factor = a * a * syn.H0_GADGET * float(cosmo.E(a)) / np.sqrt(a)
    expected = dx / (a * 1.001 - a / 1.001) * dt_factor
    v = parts[0]["Velocities"].astype(np.float64)
    big = np.abs(expected) > np.percentile(np.abs(expected), 50)
    assert np.median(np.abs(v[big] / expected[big] - 1)) < 0.01


# --- simulate only what is needed ---------------------------------------------------------

def test_only_needed_species_and_fields_are_computed():
    uni = syn.Universe(n=16, seed=4)
    parts, _ = uni.snapshot(0.9, {"gas": ["SmoothingLength"]})
    assert set(parts) == {0}
    assert set(parts[0]) == {"Coordinates", "ParticleIDs", "Masses", "SmoothingLength"}
    computed = {name for t, name in uni.computed}
    assert {t for t, _ in uni.computed} == {0}
    assert not computed & {"Temperature", "InternalEnergy", "NeutralHydrogenAbundance", "ionisation",
                           "StarFormationRate", "Metallicity", "Velocities", "ElectronAbundance"}
    assert (1, "psi") not in uni.computed and "q_dm" not in uni._lazy
    uni2 = syn.Universe(n=16, seed=4)
    parts, header = uni2.snapshot(0.9, {1: []})
    assert set(parts) == {1} and set(parts[1]) == {"Coordinates", "ParticleIDs"}
    assert header["MassTable"][1] > 0 and header["MassTable"][0] == 0
    assert {t for t, _ in uni2.computed} == {1} and "lambda3" not in uni2._lazy


def test_deterministic_for_a_seed():
    a = syn.Universe(n=12, seed=7).snapshot(0.7, ALL)[0]
    b = syn.Universe(n=12, seed=7).snapshot(0.7, ALL)[0]
    c = syn.Universe(n=12, seed=8).snapshot(0.7, ALL)[0]
    for t in a:
        for name in a[t]:
            assert np.array_equal(a[t][name], b[t][name]), (t, name)
    assert not np.array_equal(a[0]["Coordinates"], c[0]["Coordinates"])


def test_bad_needs_and_arguments_are_refused(tmp_path):
    with pytest.raises(InputError, match="needs\\['ghosts'\\]"):
        syn.normalize_needs({"ghosts": []})
    with pytest.raises(InputError, match="BH_Mass"):
        syn.normalize_needs({"gas": ["BH_Mass"]})
    with pytest.raises(InputError, match="needs"):
        syn.normalize_needs({})
    assert syn.normalize_needs({"stars": ["Metallicity"], "0": []}) == {4: ["Metallicity"], 0: []}
    # smoothing lengths of collisionless particles are the reader's to derive, not written
    assert syn.normalize_needs({1: ["SmoothingLength", "Masses"], 0: ["SmoothingLength"]}) == {
        1: ["Masses"], 0: ["SmoothingLength"]}
    for kwargs, where in (({"n": 1}, "n"), ({"format": "gadget3"}, "format"), ({"nfiles": 0}, "nfiles"),
                          ({"z_start": 0.0, "z_end": 1.0}, "z_start"), ({"box": -1.0}, "box"),
                          ({"snapshots": 0}, "snapshots")):
        with pytest.raises(InputError, match=where):
            syn.universe(tmp_path / "x", {0: []}, **kwargs)
    assert not (tmp_path / "x").exists()


def test_format1_needs_fill_the_block_order_prefix():
    out = syn.file_needs({0: ["SmoothingLength"], 5: ["BH_Mass"]}, "gadget1")
    assert out[0][:1] == ["SmoothingLength"]
    assert {"Velocities", "InternalEnergy", "Density"} <= set(out[0])
    assert "Velocities" in out[5]
    assert syn.file_needs({0: ["SmoothingLength"]}, "gadget2") == {0: ["SmoothingLength"]}
    # a GADGET block holds every type that carries it; HDF5 datasets are per type
    assert syn.file_needs({0: [], 4: ["Metallicity"]}, "gadget2") == {0: ["Metallicity"], 4: ["Metallicity"]}
    assert syn.file_needs({0: ["Velocities"], 5: []}, "gadget2") == {0: ["Velocities"], 5: ["Velocities"]}
    assert syn.file_needs({0: [], 4: ["Metallicity"]}, "hdf5") == {0: [], 4: ["Metallicity"]}
    assert syn.file_needs({1: []}, "gadget1") == {1: ["Velocities"]}


def test_star_fraction_is_stable_across_resolutions():
    """Coarse grids lack the power below a cell; the collapse field is rescaled to the star
    formation scale, so a 16³ and a 48³ run of one seed form stars in similar mass fractions."""
    fractions = []
    for n in (16, 48):
        uni = syn.Universe(n=n, seed=1)
        parts, _ = uni.snapshot(1.0, {4: []})
        fractions.append(len(parts[4]["ParticleIDs"]) / uni.npart)
    assert 0.005 < fractions[1] < 0.1
    assert 0.5 < fractions[0] / fractions[1] < 2.0


def test_before_reionisation_the_gas_is_cold_and_neutral(uni):
    z = 9.0
    parts, _ = uni.snapshot(1 / (1 + z), {0: ["Temperature", "NeutralHydrogenAbundance"]})
    g = parts[0]
    from pipeline.snapshot import derived
    t = derived.temperature(g["InternalEnergy"], g["ElectronAbundance"])
    assert np.median(t) < 100 and np.all(g["NeutralHydrogenAbundance"] > 0.99)
    after, _ = uni.snapshot(1 / (1 + 5.0), {0: ["NeutralHydrogenAbundance"]})
    assert np.median(after[0]["NeutralHydrogenAbundance"]) < 1e-3


def test_every_field_has_one_quantity_in_the_explicit_table():
    """Each field that can be asked for (and each block a derived name is written as) is made by
    an entry of the explicit table, and a snapshot asked for all of them evaluates exactly the
    table's entries that they reach (no lookup by attribute name at run time)."""
    from pipeline.synthetic.model import PIECES
    from pipeline.synthetic.quantities import QUANTITIES
    for ptype, names in syn.FIELDS.items():
        for name in names:
            for block in syn.DERIVED.get(name, (name,)):
                assert (ptype, block) in QUANTITIES, (ptype, block)
    assert {p for p, _ in QUANTITIES} == set(syn.FIELDS)
    uni = syn.Universe(n=8, seed=2)
    uni.snapshot(1.0, ALL)
    assert uni.computed == set(QUANTITIES)   # every entry is reachable from some field
    assert set(uni._lazy) == set(PIECES)
