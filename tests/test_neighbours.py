"""Cell list and Verlet lists against the O(N^2) twin and a numpy reference."""
import numpy as np
import pytest

from mixerlab import Material, Scene, Simulator
from mixerlab.settings.config import Config, ParticlesConfig, ShellConfig

pytestmark = pytest.mark.slow  # over 10 s each on the project's 2-core machine (the fast subset leaves them out)


def _dense(rng, n=3000, box=0.016):
    """Random positions (overlaps allowed, so the overlap guard is lifted) with 1:2 polydisperse radii,
    some particles placed exactly on cell boundaries."""
    x = rng.uniform(0, box, (n, 3))
    radius = rng.uniform(0.0005, 0.001, n)
    return x, radius


def _reference_rows(x, radius, cutoff_extra):
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    near = d < radius[:, None] + radius[None] + cutoff_extra
    np.fill_diagonal(near, False)
    return [np.flatnonzero(row) for row in near]


def test_cell_list_matches_brute_force():
    rng = np.random.default_rng(11)
    x, radius = _dense(rng)
    scene = Scene.from_arrays(x, radii=radius, floor=False, gravity=(0, 0, 0),
                              particle_particle=Material(friction=0.0),
                              domain_lo=(0, 0, 0), domain_hi=(0.016, 0.016, 0.016), overlap_limit=1.0)
    sim = Simulator(scene, precision="float64")
    cell = sim.cell
    x[:50] = np.round(x[:50] / cell) * cell  # exactly on cell faces, edges and corners
    sim = Simulator(scene.replace(x=x), precision="float64")
    rows = sim.neighbour_rows()
    reference = _reference_rows(x, radius, scene.skin)
    assert sum(len(r) for r in rows) > 10 * len(rows)  # dense: many neighbours each
    for got, want in zip(rows, reference):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.concatenate(sim.neighbour_rows(brute_force=True)), np.concatenate(reference))


@pytest.mark.parametrize("precision,rtol", [("float64", 1e-12), ("float32", 1e-4)])
def test_forces_match_numpy_reference(precision, rtol):
    """Frictionless elastic spheres at rest: F_i = sum_j k (r_i + r_j - d_ij) n_ij over touching j."""
    rng = np.random.default_rng(12)
    x, radius = _dense(rng, n=800)
    scene = Scene.from_arrays(x, radii=radius, floor=False, gravity=(0, 0, 0),
                              particle_particle=Material(restitution=1.0, friction=0.0),
                              domain_lo=(0, 0, 0), domain_hi=(0.016, 0.016, 0.016), overlap_limit=1.0)
    force, _ = Simulator(scene, precision=precision).forces()
    d = x[:, None] - x[None]
    dist = np.linalg.norm(d, axis=-1)
    np.fill_diagonal(dist, np.inf)
    overlap = np.clip(radius[:, None] + radius[None] - dist, 0, None)
    want = (1000.0 * overlap / dist)[..., None] * d
    want = want.sum(1)
    scale = np.abs(want).max()
    np.testing.assert_allclose(force, want, rtol=0, atol=rtol * scale)


def test_history_survives_rebuilds_and_reordering():
    """A sheared frictional pair keeps its tangential spring across many list rebuilds and
    particle re-sorts: the force equals that of a run that never rebuilds (huge skin)."""
    r = 0.00075
    x = [[0, 0, 0.01], [2 * r - 1e-5, 0, 0.01]]
    v = [[0, 0.05, 0], [0, -0.05, 0]]
    common = dict(radii=r, floor=False, gravity=(0, 0, 0), particle_particle=Material(friction=0.9),
                  domain_lo=(-0.01, -0.01, 0), domain_hi=(0.01, 0.01, 0.02))
    finals = []
    for skin, reorder in ((2e-6, 1), (3e-3, 0)):
        sim = Simulator(Scene.from_arrays(x, v, skin=skin, reorder_every=reorder, **common), precision="float64")
        sim.step(30)
        finals.append(sim.frame())
        rebuilds = sim.diagnostics()["rebuilds"]
        assert (rebuilds > 10) == (skin < 1e-5)
    np.testing.assert_allclose(finals[0].v, finals[1].v, rtol=1e-9, atol=1e-12)
    assert abs(finals[0].omega[0, 2]) > 1.0  # the tangential spring really acted


def test_reordering_at_every_rebuild_keeps_every_spring():
    """A settling frictional bed stirred by the blade, lists rebuilt every few steps: renumbering the
    particles at every rebuild (the lists are rebuilt with the springs found through the old
    numbers) gives the run that is never renumbered, to float64 rounding (sums in another order);
    dropping the springs at a renumbering would differ in the first digit."""
    config = Config(shell=ShellConfig(radius_m=0.01, height_m=0.03), particles=ParticlesConfig(count=600, bed_depth_m=0.008))
    scene = Scene.from_config(config).replace(rpm=0.0)
    sim = Simulator(scene, precision="float64")
    sim.step(int(0.05 / sim.dt))
    f = sim.frame()
    bed = scene.replace(x=f.x, v=f.v, omega=f.omega, rpm=300.0, skin=2e-5)
    runs = []
    for every in (1, 0):
        sim = Simulator(bed.replace(reorder_every=every), precision="float64")
        sim.step(300)
        runs.append((sim.frame(), sim.ids, sim.diagnostics()))
    (a, ids_a, d), (b, ids_b, _) = runs
    assert d["rebuilds"] > 50 and d["contacts"] > 400 and not np.array_equal(ids_a, ids_b)
    np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-9 * np.abs(b.v).max())
    np.testing.assert_allclose(a.omega, b.omega, rtol=0, atol=1e-9 * np.abs(b.omega).max())


def test_history_follows_a_pair_that_changes_row():
    """A pair sits in the row of the particle in the earlier cell (of the lower index in one cell).
    A sheared pair tilted across a cell face and drifting through it changes row twice while it
    touches (the leading sphere crosses first): its tangential spring goes with it (negated), and
    the result equals a run that never rebuilds."""
    r = 0.00075
    face = -0.01 + 7 * (2 * r + 2e-6)  # a y face of the small-skin run's cells
    left = np.array([0.0, face - 1e-4, 0.01])
    right = np.array([np.sqrt((2 * r) ** 2 - 3e-4**2), face - 4e-4, 0.01])  # just touching
    axis = (right - left) / np.linalg.norm(right - left)
    drift, shear = np.array([0.0, 5.0, 0.0]), np.array([0.0, 0.0, 0.05])
    x, v = [right, left], [drift - 0.05 * axis - shear, drift + 0.05 * axis + shear]
    common = dict(radii=r, floor=False, gravity=(0, 0, 0), particle_particle=Material(friction=0.9),
                  domain_lo=(-0.01, -0.01, 0), domain_hi=(0.01, 0.01, 0.02), reorder_every=0)
    finals, rows = [], set()
    for skin in (2e-6, 3e-3):
        sim = Simulator(Scene.from_arrays(x, v, skin=skin, **common), precision="float64")
        for _ in range(40):
            sim.step(1)
            if skin < 1e-5:
                rows.add(tuple(sim.state.touching.to_numpy()[:2]))  # touching pairs per row (of the 2 in use)
        finals.append(sim.frame())
    assert {(1, 0), (0, 1)} <= rows  # the contact was held in either particle's row
    assert sim.diagnostics()["rebuilds"] < 3 and finals[0].omega[0, 0] > 1.0  # the spring acted
    np.testing.assert_allclose(finals[0].v, finals[1].v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(finals[0].omega, finals[1].omega, rtol=1e-9, atol=1e-9)


def _full_lists(arrays: dict) -> dict:
    """The saved half lists with each pair written into both rows (the spring negated in the
    partner's), rows sorted: the format of a state saved with full lists."""
    nbr, nbr_n, xi = arrays["nbr"], arrays["nbr_n"], arrays["xi"]
    rows = [[[] for _ in range(nbr.shape[1])] for _ in range(2)]
    for b in range(2):
        for i in range(nbr.shape[1]):
            for a in range(nbr_n[b, i]):
                j = nbr[b, i, a]
                rows[b][i].append((j, xi[b, i, a]))
                rows[b][j].append((i, -xi[b, i, a]))
    k = max(len(r) for buffer in rows for r in buffer)
    full = dict(arrays, nbr=np.zeros((2, nbr.shape[1], k), np.int32), nbr_n=np.zeros_like(nbr_n),
                xi=np.zeros((2, nbr.shape[1], k, 3), xi.dtype))
    for b in range(2):
        for i, row in enumerate(rows[b]):
            row.sort(key=lambda entry: entry[0])
            full["nbr_n"][b, i] = len(row)
            for a, (j, h) in enumerate(row):
                full["nbr"][b, i, a], full["xi"][b, i, a] = j, h
    return full


def test_a_state_saved_with_full_lists_loads_as_half_lists():
    """A state whose lists hold each pair in both rows loads as half lists with every spring, and
    goes on as the state it was made from (to float64 rounding: the pairs sit in other rows);
    half lists whose pairs sit in either particle's row load unchanged."""
    config = Config(shell=ShellConfig(radius_m=0.01, height_m=0.03), particles=ParticlesConfig(count=600, bed_depth_m=0.008))
    scene = Scene.from_config(config)
    scene = scene.replace(rpm=300.0, v=np.random.default_rng(4).normal(0, 0.3, (scene.n, 3)))
    sim = Simulator(scene, precision="float64")
    sim.step(300)
    arrays, meta = sim.save_state()
    cur = meta["rebuilds"] % 2
    used = np.arange(arrays["nbr"].shape[2]) < arrays["nbr_n"][cur][:, None]
    assert (arrays["nbr"][cur] < np.arange(scene.n)[:, None])[used].any()  # some pairs in the higher index's row
    finals = []
    for state in (arrays, _full_lists(arrays)):
        sim = Simulator(scene, precision="float64")
        sim.load_state(state, meta)
        sim.step(200)
        finals.append((sim.frame(), sim.diagnostics()["contacts"]))
    (a, contacts_a), (b, contacts_b) = finals
    assert contacts_a == contacts_b > 20
    np.testing.assert_allclose(b.v, a.v, rtol=0, atol=1e-9 * np.abs(a.v).max())
    np.testing.assert_allclose(b.omega, a.omega, rtol=0, atol=1e-9 * np.abs(a.omega).max())


def test_neighbour_buffer_grows_instead_of_clipping():
    """With 8 slots and a dense cluster, the lists grow to hold every neighbour (each pair sits in
    the row of its lower index, so a row needs up to the larger of a particle's higher and lower
    partner counts)."""
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 0.004, (200, 3))
    scene = Scene.from_arrays(x, radii=0.0005, floor=False, gravity=(0, 0, 0), max_neighbours=8,
                              domain_lo=(-0.01, -0.01, -0.01), domain_hi=(0.01, 0.01, 0.01), overlap_limit=1.0)
    sim = Simulator(scene, precision="float64")
    reference = _reference_rows(x, scene.radius, scene.skin)
    need = max(max((r > i).sum(), (r < i).sum()) for i, r in enumerate(reference))
    assert need > 8
    assert sim.diagnostics()["neighbour_slots"] >= need
    for got, want in zip(sim.neighbour_rows(), reference):
        np.testing.assert_array_equal(got, want)


def test_a_row_that_is_exactly_full_keeps_every_neighbour():
    """Rows of exactly max_neighbours slots: the candidates scanned after the row filled up must
    not displace its last partner (every pair the O(N^2) search finds is kept)."""
    rng = np.random.default_rng(0)
    x, radius = _dense(rng)
    common = dict(radii=radius, floor=False, gravity=(0, 0, 0), particle_particle=Material(friction=0.0),
                  domain_lo=(0, 0, 0), domain_hi=(0.016, 0.016, 0.016), overlap_limit=1.0)
    probe = Simulator(Scene.from_arrays(x, **common), precision="float64")
    longest = int(probe.state.nbr_n.to_numpy()[probe.list_buffer].max())
    assert int(probe.state.rev_n.to_numpy().max()) <= longest  # the reverse rows fit too: no growth
    sim = Simulator(Scene.from_arrays(x, max_neighbours=longest, **common), precision="float64")
    assert sim.state.nbr.shape[2] == longest  # the largest row is exactly full
    reference = _reference_rows(x, radius, sim.scene.skin)
    for got, want in zip(sim.neighbour_rows(), reference):
        np.testing.assert_array_equal(got, want)
