"""The world on terrain: elevation models (GeoTIFF edge cases, .npy, the Gale DEM), the
``[terrain]`` scenario section, launches over terrain, and the simulator on terrain (3-D
antenna ranges, blocked links dropped or NLOS); flat scenarios keep main's numbers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA, small_scenario

from phalanx._meta import config_hash
from phalanx.cli import main
from phalanx.core.validation import validate_mapping
from phalanx.errors import ConfigError, DataError
from phalanx.io.dem import read_dem
from phalanx.models.deployment import terrain_landing_point
from phalanx.models.terrain import Terrain, flat_terrain
from phalanx.scenario import builtin_scenario_names, load_scenario
from phalanx.scenario.model import NoiseConfig, Scenario, TerrainConfig
from phalanx.simulation.run import simulate
from phalanx.simulation.team import simulate_team_truth
from phalanx.simulation.truth import simulate_truth

rasterio = pytest.importorskip("rasterio", reason="rasterio (the 'terrain' extra) not installed")
from rasterio.transform import Affine  # noqa: E402

GALE = SHARED_DATA / "dem" / "gale_crater_1m.tif"
needs_gale = pytest.mark.skipif(
    not GALE.exists(), reason=f"Gale DEM not found at {GALE} (shared data folder absent; set "
    "PHALANX_DATA to the data folder)")

# main's numbers before terrain existed (commit 066c284), simulate_truth seed 11: sums of
# the true poses, node positions and range values, the range count, the odometry sum
FLAT_REFERENCE = {
    "anchored": [105547.47548559157, 834.1088706663381, 1331564.2134641518, 62382,
                 1671886.5707963267],
    "articulation": [144345.5687209073, 412.15928978220256, 816580.8848341623, 42650,
                     2246352.1415926535],
    "baseline": [54158.14124550945, 409.9934631827807, 323664.7834778271, 15982,
                 507627.92729521805],
    "collinear": [147705.9313089611, 372.54945212359917, 453856.1257517844, 25656,
                  2463312.1415926535],
    "dead_reckoning": [105547.47548559157, 0.0, 0.0, 0, 1671886.5707963267],
    "default": [105547.47548559157, 834.1088706663381, 1331564.2134641518, 62382,
                1671886.5707963267],
    "flip": [25451.31370432384, 30.088005078288905, 51515.89031152736, 2638,
             252475.57079632682],
}
DEFAULT_EKF_SEED5 = (0.1953353056017635, 0.1386725487802277)  # rover, node RMSE on main

NOISE_FREE = NoiseConfig(
    sigma_range_m=0.0, sigma_odometry_scale=0.0, sigma_speed_mps=0.0, gyro_drift_dph=0.0,
    gyro_arw_deg_per_sqrt_h=0.0, sigma_launch_range_fraction=0.0, sigma_launch_azimuth_deg=0.0,
    sigma_anchor_m=0.0)


def _write_tif(path: Path, heights, transform=None, crs="EPSG:32633", nodata=None) -> Path:
    heights = np.asarray(heights, dtype="float32")
    transform = transform if transform is not None else Affine(1.0, 0.0, 500000.0,
                                                                0.0, -1.0, 4000000.0)
    with rasterio.open(path, "w", driver="GTiff", height=heights.shape[0],
                       width=heights.shape[1], count=1, dtype="float32", crs=crs,
                       transform=transform, nodata=nodata) as dst:
        dst.write(heights, 1)
    return path


def _crater_scenario(**terrain) -> object:
    config = dict(kind="crater", seed=3, crater=dict(centre_xy_m=(30.0, 20.0), radius_m=25.0,
                                                     depth_m=8.0, rim_height_m=3.0))
    config.update(terrain)
    return small_scenario(terrain=TerrainConfig(**config))


def test_flat_scenarios_keep_mains_numbers():
    """No [terrain]: every built-in one-rover scenario draws main's exact truth and ranges,
    and the default EKF run gives main's errors (to 1e-9)."""
    assert set(FLAT_REFERENCE) <= set(builtin_scenario_names())
    for name in builtin_scenario_names():
        scenario = load_scenario(name)
        if scenario.rover is None or scenario.terrain is not None:
            continue
        truth, stream = simulate_truth(scenario, np.random.default_rng(11))
        got = [truth.rover_poses.sum(), truth.node_xy.sum(), stream.range_m.sum(),
               stream.range_m.size, stream.odometry.sum()]
        np.testing.assert_allclose(got, FLAT_REFERENCE[name], rtol=1e-12, err_msg=name)
        assert truth.node_z_m is None and truth.rover_z_m is None and truth.terrain is None
    assert config_hash(load_scenario("default")) == "c6aae810ebfe7dda"  # main's, unchanged
    metrics = simulate(load_scenario("default"), 5).metrics
    np.testing.assert_allclose([metrics.rover_rmse_m, metrics.node_rmse_m], DEFAULT_EKF_SEED5,
                               rtol=1e-9)


def test_noise_free_terrain_run_ranges_are_the_3d_antenna_distances():
    """Without noise the rover retraces its planned horizontal path, and every range is the
    3-D distance between antennas antenna_height_m above the ground."""
    scenario = _crater_scenario(antenna_height_m=0.7).model_copy(update={"noise": NOISE_FREE})
    truth, stream = simulate_truth(scenario, np.random.default_rng(0))
    np.testing.assert_allclose(truth.rover_poses, truth.planned_poses, atol=1e-9)
    terrain = truth.terrain
    np.testing.assert_allclose(truth.rover_z_m, terrain.height(truth.rover_poses[:, :2]))
    np.testing.assert_allclose(truth.node_z_m, terrain.height(truth.node_xy))
    rover = np.column_stack([truth.rover_poses[:, :2], truth.rover_z_m + 0.7])
    nodes = np.column_stack([truth.node_xy, truth.node_z_m + 0.7])

    def antenna(member, step):
        return np.where((member < 0)[:, None], rover[step], nodes[np.maximum(member, 0)])

    a = antenna(stream.range_member, stream.range_step)
    b = antenna(stream.range_other, stream.range_step)
    np.testing.assert_allclose(stream.range_m, np.linalg.norm(a - b, axis=1), atol=1e-9)
    assert np.ptp(truth.node_z_m) > 1.0, "the nodes should land at different heights"
    # the odometry reads along the ground: more than the horizontal distance on slopes
    along = stream.odometry[:, 2]
    driving = along > 0.0  # not turning in place
    assert (along[driving] >= 0.1 - 1e-12).all() and along.max() > 0.1 * 1.01


def test_blocked_links_are_dropped_or_nlos():
    """Crater: 'drop' keeps only links with line of sight (and some are blocked); 'nlos'
    keeps every in-range link, the blocked ones longer by at least nlos_bias_m."""
    scenario = _crater_scenario(antenna_height_m=0.3).model_copy(update={"noise": NOISE_FREE})
    drop_truth, drop = simulate_truth(scenario, np.random.default_rng(1))
    nlos_sc = _crater_scenario(antenna_height_m=0.3, blocked="nlos", nlos_bias_m=0.5,
                               nlos_tail_mean_m=1.0).model_copy(update={"noise": NOISE_FREE})
    _, nlos = simulate_truth(nlos_sc, np.random.default_rng(1))
    assert nlos.range_m.size > drop.range_m.size, "the crater should block some links"
    terrain = drop_truth.terrain
    rover = terrain.surface_point(drop_truth.rover_poses[:, :2], 0.3)
    nodes = terrain.surface_point(drop_truth.node_xy, 0.3)

    def ends(stream):
        pick = lambda m: np.where((m < 0)[:, None], rover[stream.range_step],  # noqa: E731
                                  nodes[np.maximum(m, 0)])
        return pick(stream.range_member), pick(stream.range_other)

    assert terrain.line_of_sight(*ends(drop)).all()
    a, b = ends(nlos)
    seen = terrain.line_of_sight(a, b)
    excess = nlos.range_m - np.linalg.norm(a - b, axis=1)
    np.testing.assert_allclose(excess[seen], 0.0, atol=1e-9)
    assert (excess[~seen] >= 0.5 - 1e-9).all() and excess[~seen].mean() > 1.0
    assert (~seen).sum() == nlos.range_m.size - drop.range_m.size


def test_terrain_landing_along_ground_and_ballistic():
    """Along the ground: the surface distance to the landing is the launch range (a 30
    degree slope: cos(30) of it horizontally); ballistic: the level-ground range on a plane,
    shorter uphill, longer downhill."""
    x = np.arange(0.0, 101.0)
    slope = Terrain(np.tile(np.tan(np.radians(30.0)) * x, (11, 1)), (0.0, -5.0), (1.0, 1.0))
    start = np.array([20.0, 0.0])
    up = terrain_landing_point(start, 0.0, 20.0, slope, "along_ground")
    assert up[0] - 20.0 == pytest.approx(20.0 * math.cos(math.radians(30.0)), abs=1e-9)
    level = flat_terrain((-50.0, 50.0, -50.0, 50.0), 1.0)
    flat = terrain_landing_point(np.zeros(2), 0.3, 20.0, level, "ballistic")
    np.testing.assert_allclose(flat, 20.0 * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-9)
    uphill = terrain_landing_point(start, 0.0, 20.0, slope, "ballistic")[0] - 20.0
    downhill = 60.0 - terrain_landing_point(np.array([60.0, 0.0]), math.pi, 20.0, slope,
                                            "ballistic")[0]
    # analytic: tan(a) s (1 - s/rho) = tan(30) s  ->  s = rho (1 - tan 30), uphill at 45 deg
    assert uphill == pytest.approx(20.0 * (1.0 - math.tan(math.radians(30.0))), abs=1e-6)
    assert downhill == pytest.approx(20.0 * (1.0 + math.tan(math.radians(30.0))), abs=1e-6)
    np.testing.assert_array_equal(terrain_landing_point(start, 1.0, 0.0, slope), start)


def test_synthetic_terrain_seeding():
    """No fixed seed: the run's seed gives the map (same seed, same map; another seed,
    another map) and leaves the run's own draws alone; a fixed seed gives one map."""
    free = small_scenario(terrain=TerrainConfig(kind="rough"))
    t1, _ = simulate_truth(free, np.random.default_rng(4))
    t2, _ = simulate_truth(free, np.random.default_rng(4))
    t3, _ = simulate_truth(free, np.random.default_rng(5))
    np.testing.assert_array_equal(t1.terrain.heights_m, t2.terrain.heights_m)
    assert not np.array_equal(t1.terrain.heights_m, t3.terrain.heights_m)
    flat, _ = simulate_truth(small_scenario(), np.random.default_rng(4))
    assert t1.odometry_scale == flat.odometry_scale
    np.testing.assert_array_equal(t1.gyro_bias_radps, flat.gyro_bias_radps)
    fixed = small_scenario(terrain=TerrainConfig(kind="rough", seed=9))
    f4, _ = simulate_truth(fixed, np.random.default_rng(4))
    f5, _ = simulate_truth(fixed, np.random.default_rng(5))
    np.testing.assert_array_equal(f4.terrain.heights_m, f5.terrain.heights_m)


def test_terrain_run_with_the_ekf_runs():
    """The default EKF on a terrain run runs and stays within metres."""
    result = simulate(_crater_scenario(), 2)
    assert np.isfinite(result.metrics.rover_rmse_m) and result.metrics.rover_rmse_m < 10.0


def test_geotiff_north_up_is_read_into_the_scenario_frame(tmp_path):
    """Rows run south in the file and along +y in the terrain; the origin defaults to the
    grid centre, or lies where origin_m puts it on the map."""
    heights = np.arange(12.0).reshape(3, 4)  # row 0 north
    path = _write_tif(tmp_path / "t.tif", heights)
    t = read_dem(path)
    assert t.shape == (3, 4) and t.spacing_m == (1.0, 1.0)
    assert t.extent_m == (-1.5, 1.5, -1.0, 1.0)
    assert t.height(np.array([-1.5, 1.0])) == 0.0  # north-west corner
    assert t.height(np.array([1.5, -1.0])) == 11.0  # south-east corner
    shifted = read_dem(path, origin_m=(500000.5, 3999997.5))  # the south-west cell centre
    assert shifted.height(np.array([0.0, 0.0])) == 8.0


def test_geotiff_non_square_and_foot_pixels(tmp_path):
    heights = np.random.default_rng(0).normal(size=(5, 6))
    t = read_dem(_write_tif(tmp_path / "ns.tif", heights,
                            Affine(2.0, 0.0, 500000.0, 0.0, -0.5, 4000000.0)))
    assert t.spacing_m == (2.0, 0.5)
    np.testing.assert_allclose(t.heights_m, heights[::-1].astype("float32"))
    feet = read_dem(_write_tif(tmp_path / "ft.tif", heights, crs="EPSG:2227"))  # US ft
    assert feet.spacing_m[0] == pytest.approx(0.3048006096, rel=1e-6)


@pytest.mark.parametrize("case, expected", [
    ("rotated", "rotated or sheared"),
    ("geographic", "geographic CRS"),
    ("no_crs", "no coordinate reference system"),
    ("nodata", "nodata or not finite"),
    ("suffix", "unknown elevation model format"),
    ("npy_no_resolution", "needs resolution_m"),
    ("garbage", "not a readable GeoTIFF"),
])
def test_bad_elevation_models_are_one_clear_error(tmp_path, case, expected):
    heights = np.ones((4, 4))
    if case == "rotated":
        path = _write_tif(tmp_path / "r.tif", heights, Affine(1.0, 0.2, 0.0, 0.1, -1.0, 0.0))
    elif case == "geographic":
        path = _write_tif(tmp_path / "g.tif", heights,
                          Affine(1e-5, 0.0, 137.0, 0.0, -1e-5, -4.0), crs="EPSG:4326")
    elif case == "no_crs":
        path = _write_tif(tmp_path / "n.tif", heights, crs=None)
    elif case == "nodata":
        heights[1, 2] = -32767.0
        path = _write_tif(tmp_path / "d.tif", heights, nodata=-32767.0)
    elif case == "suffix":
        path = tmp_path / "m.asc"
        path.write_text("1 2\n")
    elif case == "npy_no_resolution":
        path = tmp_path / "h.npy"
        np.save(path, heights)
    else:
        path = tmp_path / "bad.tif"
        path.write_bytes(b"not a tiff at all")
    with pytest.raises(DataError, match=expected) as info:
        read_dem(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_nodata_fill_and_assume_metres(tmp_path):
    heights = np.arange(16.0).reshape(4, 4)
    heights[1, 2] = -32767.0
    t = read_dem(_write_tif(tmp_path / "d.tif", heights, nodata=-32767.0), fill_nodata=True)
    assert np.isfinite(t.heights_m).all() and t.heights_m.max() == 15.0
    assert read_dem(_write_tif(tmp_path / "n.tif", heights, crs=None),
                    assume_metres=True, fill_nodata=True).spacing_m == (1.0, 1.0)


def test_npy_dem_rows_run_south(tmp_path):
    np.save(tmp_path / "h.npy", np.array([[1.0, 2.0], [3.0, 4.0]]))
    t = read_dem(tmp_path / "h.npy", resolution_m=2.0)
    assert t.extent_m == (-1.0, 1.0, -1.0, 1.0)
    assert t.height(np.array([-1.0, 1.0])) == 1.0 and t.height(np.array([1.0, -1.0])) == 4.0


@needs_gale
def test_gale_dem_is_read_with_its_georeference():
    """337 x 348 cells of 1 m, heights -4472.7..-4437.9 m, the file's north-west pixel at
    the terrain's north-west corner."""
    t = read_dem(GALE)
    assert t.shape == (337, 348) and t.spacing_m == (1.0, 1.0)
    assert t.heights_m.min() == pytest.approx(-4472.67, abs=0.01)
    assert t.heights_m.max() == pytest.approx(-4437.88, abs=0.01)
    with rasterio.open(GALE) as src:
        raw = src.read(1)
    x_min, x_max, y_min, y_max = t.extent_m
    assert t.height(np.array([x_min, y_max])) == pytest.approx(float(raw[0, 0]))
    assert t.height(np.array([x_max, y_min])) == pytest.approx(float(raw[-1, -1]))


@needs_gale
def test_scenario_on_the_gale_dem(tmp_path):
    """A scenario file naming the DEM by a path relative to itself simulates on it."""
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "gale.tif").symlink_to(GALE)
    scenario_file = tmp_path / "gale.toml"
    scenario_file.write_text(
        'name = "gale"\n[rover]\nwaypoints_m = [[40.0, 0.0], [40.0, 30.0]]\n'
        '[[nodes]]\nlaunch_at_distance_m = 5\nrange_m = 15\nazimuth_deg = 90\n'
        '[terrain]\ndem = "maps/gale.tif"\n')
    scenario = load_scenario(scenario_file)
    assert Path(scenario.terrain.dem).is_absolute()
    truth, stream = simulate_truth(scenario, np.random.default_rng(0))
    assert truth.rover_z_m.min() < -4400.0 and stream.range_m.size > 0


def test_terrain_section_errors(tmp_path, capsys):
    """A missing dem file, both sources, a drive off the map (one rover's, a team rover's):
    one clear error each, exit code 2 from the CLI."""
    bad = tmp_path / "s.toml"
    bad.write_text('[rover]\nwaypoints_m = [[10.0, 0.0]]\n[terrain]\ndem = "none.tif"\n')
    with pytest.raises(ConfigError, match=r"terrain\.dem: no such elevation model file"):
        load_scenario(bad)
    rc = main(["simulate", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "terrain.dem" in err and "Traceback" not in err
    with pytest.raises(ConfigError, match="exactly one of 'dem'"):
        validate_mapping(TerrainConfig, {"dem": "a.tif", "kind": "crater"}, "s.toml")
    team_off = validate_mapping(Scenario, {**load_scenario("team").model_dump(), "terrain": {
        "kind": "rough", "extent_m": (-10.0, 70.0, -10.0, 30.0)}}, "team")
    with pytest.raises(ConfigError, match=r"planned drive of rovers\[0\] leaves the map"):
        simulate_team_truth(team_off, np.random.default_rng(0))
    off = small_scenario(terrain=TerrainConfig(kind="rough", extent_m=(-10.0, 10.0, -10, 10)))
    with pytest.raises(ConfigError, match="planned drive leaves the map"):
        simulate_truth(off, np.random.default_rng(0))
    fine = small_scenario(terrain=TerrainConfig(kind="rough", resolution_m=0.01))
    with pytest.raises(ConfigError, match=r"terrain\.resolution_m: .* beyond the bound"):
        simulate_truth(fine, np.random.default_rng(0))


def test_terrain_figures_and_builtin_crater(tmp_path):
    """`phalanx simulate crater` writes the map on its hillshade with the node links (some
    blocked by the rim) and the elevation profile."""
    from phalanx.simulation.terrain import link_visibility

    scenario = load_scenario("crater")
    truth, _ = simulate_truth(scenario, np.random.default_rng(0))
    links = link_visibility(truth, scenario.terrain)
    assert (~links.node_seen).any() and links.node_seen.any()
    assert links.rover_blocked.sum() > 0
    assert main(["simulate", "crater", "--out", str(tmp_path)]) == 0
    for name in ("map", "error", "profile"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


def test_terrain_study_generators():
    """The crater generator puts floor targets 5-18 m and rim targets within 2 m inside the
    28 m rim from the crater centre, on the crater or (ground = 'flat') without it; the
    baseline generator's terrain = 'flat' is the flat scenario itself."""
    from phalanx.experiments.generators import CRATER_CENTRE_XY_M, baseline, crater

    for placement, (lo, hi) in (("floor", (5.0, 18.0)), ("rim", (26.0, 28.0))):
        s = crater({"placement": placement, "n_nodes": 8, "n_anchors": 2},
                   np.random.default_rng(0))
        r = np.linalg.norm(np.array([n.target_xy_m for n in s.nodes]) - CRATER_CENTRE_XY_M,
                           axis=1)
        assert ((r >= lo - 1e-3) & (r <= hi + 1e-3)).all() and s.terrain.kind == "crater"
        flat = crater({"placement": placement, "n_nodes": 8, "n_anchors": 2, "ground": "flat"},
                      np.random.default_rng(0))
        assert flat.terrain is None and flat.nodes == s.nodes
    plain = baseline({"n_nodes": 5}, np.random.default_rng(3))
    assert baseline({"n_nodes": 5, "terrain": "flat"}, np.random.default_rng(3)) == plain
    assert baseline({"n_nodes": 5, "terrain": "rough"},
                    np.random.default_rng(3)).terrain.kind == "rough"


def _study_table(keys: dict[str, list], values, runs: int = 40):
    """A results table: one configuration per combination of ``keys``, ``runs`` runs each
    with run indices 0.. (paired across configurations); ``values(config, base)`` gives
    the (node, rover, ranges) columns from a shared per-run base draw."""
    import itertools

    import pyarrow as pa

    base = np.random.default_rng(0).uniform(0.5, 1.5, runs)
    cols: dict[str, list] = {"estimator": [], "run_index": [], "node_rmse_m": [],
                             "rover_rmse_m": [], "n_ranges_used": []}
    cols.update({f"param_{k}": [] for k in keys})
    for combo in itertools.product(*keys.values()):
        config = dict(zip(keys, combo, strict=True))
        node, rover, ranges = values(config, base)
        for k, v in config.items():
            cols[f"param_{k}"] += [v] * runs
        cols["estimator"] += ["ekf"] * runs
        cols["run_index"] += list(range(runs))
        cols["node_rmse_m"] += list(node)
        cols["rover_rmse_m"] += list(rover)
        cols["n_ranges_used"] += list(ranges)
    return pa.table(cols)


def test_terrain_findings_on_known_answers(monkeypatch):
    """Rough = 2x flat (paired) and anchors that halve: both findings hold; rough equal to
    flat and anchors that do nothing: both fail. Crater: fewer ranges and a better rim hold;
    the reverse fails."""
    from phalanx.experiments import findings
    from phalanx.experiments.findings import terrain_crater_findings, terrain_rough_findings

    monkeypatch.setattr(findings, "BOOTSTRAP_RESAMPLES", 200)  # known answers: enough

    keys = {"terrain": ["flat", "rough"], "n_nodes": [5, 15], "n_anchors": [0, 2]}

    def rough(factor, cut):
        def values(c, base):
            scale = (factor if c["terrain"] == "rough" else 1.0) * (cut if c["n_anchors"] else 1)
            return base * scale, base * scale, 1000 * base
        return values

    assert [f.reproduced for f in terrain_rough_findings(_study_table(keys, rough(2.0, 0.4)))] \
        == [True, True]
    assert [f.reproduced for f in terrain_rough_findings(_study_table(keys, rough(1.0, 1.0)))] \
        == [False, False]
    keys = {"placement": ["floor", "rim"], "ground": ["crater", "flat"], "n_anchors": [0, 2]}

    def crater(rim_factor, range_factor):
        def values(c, base):
            node = base * (rim_factor if c["placement"] == "rim" else 1.0)
            ranges = 1000 * base * (range_factor if c["ground"] == "crater" else 1.0)
            return node, base, ranges
        return values

    assert [f.reproduced for f in terrain_crater_findings(_study_table(keys, crater(0.5, 0.8)))] \
        == [True, True]
    assert [f.reproduced for f in terrain_crater_findings(_study_table(keys, crater(2.0, 1.0)))] \
        == [False, False]
