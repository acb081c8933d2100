"""The terrain model: heights and gradients (bilinear, vs finite differences), line of sight
(analytic cases, a brute-force check on random terrains, monotone in antenna height),
synthetic generators, the terrain-aware motion step with its Jacobians, and any [terrain]
table validating or failing with one clear error (Hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phalanx.core.validation import validate_mapping
from phalanx.errors import ConfigError
from phalanx.models.motion import (
    ground_motion_jacobians,
    ground_motion_step,
    integrate_ground_poses,
    integrate_poses,
    motion_step,
)
from phalanx.models.numerical import numerical_jacobian
from phalanx.models.terrain import Terrain, crater, flat_terrain, ridge, rough
from phalanx.scenario.model import Scenario

EXTENT = (-50.0, 50.0, -40.0, 40.0)


def _random_terrain(seed: int, spacing=(1.0, 1.0), shape=(30, 40)) -> Terrain:
    rng = np.random.default_rng(seed)
    return Terrain(rng.normal(0.0, 2.0, shape), (-3.0, 2.0), spacing)


def _interior_points(terrain: Terrain, rng: np.random.Generator, n: int) -> np.ndarray:
    """Points away from grid lines (the bilinear surface is smooth there)."""
    x_min, x_max, y_min, y_max = terrain.extent_m
    dx, dy = terrain.spacing_m
    cells = rng.integers(0, [int((x_max - x_min) / dx), int((y_max - y_min) / dy)], (n, 2))
    frac = rng.uniform(0.1, 0.9, (n, 2))
    return np.array([x_min, y_min]) + (cells + frac) * np.array([dx, dy])


def test_height_interpolates_grid_points_and_planes_exactly():
    """Grid points give their heights; a tilted plane is reproduced everywhere (bilinear)."""
    rows, cols = 5, 7
    x = 10.0 + 2.0 * np.arange(cols)
    y = -4.0 + 0.5 * np.arange(rows)
    xx, yy = np.meshgrid(x, y)
    plane = 3.0 + 0.2 * xx - 0.7 * yy
    t = Terrain(plane, (10.0, -4.0), (2.0, 0.5))
    np.testing.assert_allclose(t.height(np.stack([xx, yy], -1)), plane, atol=1e-12)
    pts = np.random.default_rng(0).uniform([10.0, -4.0], [22.0, -2.0], (50, 2))
    np.testing.assert_allclose(t.height(pts), 3.0 + 0.2 * pts[:, 0] - 0.7 * pts[:, 1],
                               atol=1e-12)
    np.testing.assert_allclose(t.gradient(pts), np.tile([0.2, -0.7], (50, 1)), atol=1e-12)


def test_height_off_the_grid_is_the_nearest_edge():
    t = Terrain(np.array([[0.0, 1.0], [2.0, 3.0]]), (0.0, 0.0), (1.0, 1.0))
    assert t.height(np.array([-5.0, -5.0])) == 0.0
    assert t.height(np.array([9.0, 0.5])) == pytest.approx(2.0)
    np.testing.assert_allclose(t.gradient(np.array([9.0, 0.5])), [0.0, 2.0])


@pytest.mark.parametrize("spacing", [(1.0, 1.0), (2.0, 0.5)])
def test_gradient_and_hessian_match_finite_differences(spacing):
    t = _random_terrain(1, spacing)
    rng = np.random.default_rng(2)
    for p in _interior_points(t, rng, 20):
        num = numerical_jacobian(lambda q: t.height(q), p, step=1e-5)[0]
        np.testing.assert_allclose(t.gradient(p), num, atol=1e-6)
        num_h = numerical_jacobian(lambda q: t.gradient(q), p, step=1e-5)
        np.testing.assert_allclose(t.hessian(p), num_h, atol=1e-5)


def test_wall_blocks_the_pair_across_it_and_not_the_pair_above_it():
    """A 5 m wall along x = 0: ground antennas either side are blocked; a pair on the same
    side, or high enough to clear it, is not."""
    h = np.zeros((21, 41))
    h[:, 20] = 5.0  # x = 0 (origin -20, 1 m)
    t = Terrain(h, (-20.0, -10.0), (1.0, 1.0))
    a = np.array([[-10.0, 0.0, 1.0], [-10.0, 0.0, 1.0], [-10.0, 0.0, 6.0], [-10, -5, 1]])
    b = np.array([[10.0, 3.0, 1.0], [-2.0, 4.0, 1.0], [10.0, 0.0, 6.0], [-10, 5, 1]])
    np.testing.assert_array_equal(t.line_of_sight(a, b), [False, True, True, True])
    # just below the wall's top: blocked; the clearance margin blocks a grazing pair
    assert not t.line_of_sight(np.array([[-10, 0, 4.9]]), np.array([[10, 0, 4.9]]))[0]
    assert not t.line_of_sight(np.array([[-10, 0, 5.2]]), np.array([[10, 0, 5.2]]),
                               clearance_m=0.5)[0]


def test_crater_rim_blocks_floor_to_plain_but_not_floor_to_floor():
    """Antennas 1 m up on the crater floor see each other; one on the floor and one outside
    the rim do not; two high above the rim do."""
    t = crater(np.random.default_rng(0), EXTENT, radius_m=30.0, depth_m=8.0,
               rim_height_m=3.0, roughness_m=0.0)
    floor = t.surface_point(np.array([[-5.0, 0.0], [8.0, 3.0]]), 1.0)
    plain = t.surface_point(np.array([[45.0, 0.0], [45.0, 0.0]]), 1.0)
    assert t.line_of_sight(floor[:1], floor[1:])[0]
    assert not t.line_of_sight(floor, plain).any()
    high = floor + [0.0, 0.0, 20.0]
    assert t.line_of_sight(high, plain + [0.0, 0.0, 20.0]).all()


def test_flat_terrain_never_blocks_antennas_above_it():
    t = flat_terrain((-10.0, 10.0, -10.0, 10.0), 2.0)
    pts = np.random.default_rng(3).uniform(-10, 10, (100, 2, 2))
    a = np.column_stack([pts[:, 0], np.full(100, 2.01)])
    b = np.column_stack([pts[:, 1], np.full(100, 2.5)])
    assert t.line_of_sight(a, b).all()
    assert t.line_of_sight(np.empty((0, 3)), np.empty((0, 3))).shape == (0,)


@pytest.mark.parametrize("seed", range(4))
def test_line_of_sight_agrees_with_dense_brute_force(seed):
    """On random rough terrains, the vectorized test equals an 18x denser sampling of every
    segment, except for grazing pairs (brute-force clearance within 2 cm of zero)."""
    rng = np.random.default_rng(seed)
    t = rough(rng, (-30.0, 30.0, -30.0, 30.0), 1.0, rms_height_m=2.0, correlation_length_m=4.0)
    xy = rng.uniform(-28.0, 28.0, (150, 2, 2))
    z = t.height(xy) + rng.uniform(0.2, 3.0, (150, 2))
    a = np.column_stack([xy[:, 0], z[:, 0]])
    b = np.column_stack([xy[:, 1], z[:, 1]])
    fast = t.line_of_sight(a, b)
    s = np.linspace(0.0, 1.0, 6000)[1:-1]  # <= 1.4 cm apart: 18x denser
    pts = a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]
    clearance = (pts[..., 2] - t.height(pts[..., :2])).min(axis=1)
    decided = np.abs(clearance) > 0.02
    assert decided.mean() > 0.9
    assert 0.1 < fast.mean() < 0.9, "the case should have both visible and blocked pairs"
    np.testing.assert_array_equal(fast[decided], clearance[decided] > 0.0)


def test_synthetic_terrains_are_seeded_and_shaped():
    """Same generator seed, same terrain; the crater's floor and rim and the ridge's crest
    have their parameters' heights (no roughness); the rough field has its RMS."""
    a = rough(np.random.default_rng(5), EXTENT, 1.0, 1.5, 8.0)
    b = rough(np.random.default_rng(5), EXTENT, 1.0, 1.5, 8.0)
    np.testing.assert_array_equal(a.heights_m, b.heights_m)
    assert a.heights_m.std() == pytest.approx(1.5)
    assert a.shape == (81, 101)
    c = crater(np.random.default_rng(0), EXTENT, radius_m=30.0, depth_m=8.0, rim_height_m=3.0,
               roughness_m=0.0)
    assert c.height(np.array([0.0, 0.0])) == pytest.approx(-8.0)
    assert c.height(np.array([30.0, 0.0])) == pytest.approx(3.0)
    r = ridge(np.random.default_rng(0), EXTENT, point_xy_m=(5.0, 0.0), azimuth_deg=90.0,
              height_m=6.0, half_width_m=10.0, roughness_m=0.0)
    assert r.height(np.array([5.0, 17.0])) == pytest.approx(6.0)
    assert r.height(np.array([15.0, 0.0])) == pytest.approx(6.0 * np.exp(-0.5))


@pytest.mark.parametrize("r", [3, 4])
def test_ground_motion_jacobians_match_finite_differences(r):
    t = _random_terrain(7)
    rng = np.random.default_rng(8)
    speed, dt = 0.3, 1.0
    for p in _interior_points(t, rng, 10):
        rover = np.concatenate([p, [rng.uniform(-np.pi, np.pi)], [1.02][: r - 3]])
        jf, jg = ground_motion_jacobians(rover, speed, dt, t)
        num_f = numerical_jacobian(lambda x: ground_motion_step(x, speed, 0.02, dt, t), rover,
                                   step=1e-6)
        np.testing.assert_allclose(jf, num_f, atol=1e-6)

        def with_noise(n, rover=rover):
            return ground_motion_step(rover, speed + n[0], 0.02 + n[1], dt, t)

        np.testing.assert_allclose(jg, numerical_jacobian(with_noise, np.zeros(2)), atol=1e-7)


def test_ground_motion_on_a_slope_moves_cos_pitch_and_on_flat_as_before():
    """Up a 30 degree slope a 1 m step along the ground is cos(30 deg) m horizontally; across
    it the full metre; on a level plane the step and the integration equal the flat ones."""
    x = np.arange(0.0, 21.0)
    slope = Terrain(np.tile(np.tan(np.radians(30.0)) * x, (11, 1)), (0.0, -5.0), (1.0, 1.0))
    up = ground_motion_step(np.array([5.0, 0.0, 0.0]), 1.0, 0.0, 1.0, slope)
    assert up[0] == pytest.approx(5.0 + np.cos(np.radians(30.0)))
    across = ground_motion_step(np.array([5.0, 0.0, np.pi / 2]), 1.0, 0.0, 1.0, slope)
    assert across[1] == pytest.approx(1.0)
    level = flat_terrain((-100.0, 100.0, -100.0, 100.0), 4.0)
    rover = np.array([1.0, 2.0, 0.3, 1.01])
    np.testing.assert_allclose(ground_motion_step(rover, 0.2, 0.05, 1.0, level),
                               motion_step(rover, 0.2, 0.05, 1.0), atol=1e-14)
    rng = np.random.default_rng(0)
    speed, turn = rng.uniform(0, 0.2, 50), rng.normal(0, 0.05, 50)
    np.testing.assert_allclose(
        integrate_ground_poses(rover[:3], speed, turn, np.ones(50), level),
        integrate_poses(rover[:3], speed, turn, np.ones(50)), atol=1e-12)


def test_integrate_ground_poses_is_the_step_repeated():
    t = _random_terrain(9)
    rng = np.random.default_rng(1)
    speed, turn = rng.uniform(0.1, 0.3, 30), rng.normal(0.0, 0.05, 30)
    poses = integrate_ground_poses(np.array([5.0, 10.0, 0.2]), speed, turn, np.ones(30), t)
    pose = np.array([5.0, 10.0, 0.2])
    for k in range(30):
        pose = ground_motion_step(pose, speed[k], turn[k], 1.0, t)
        np.testing.assert_allclose(poses[k + 1], pose, atol=1e-12)


_ANY = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True),
                 st.text(max_size=6), st.lists(st.floats(-100, 100), max_size=5))
_FIELDS = ["dem", "kind", "resolution_m", "origin_m", "extent_m", "seed", "antenna_height_m",
           "blocked", "clearance_m", "nlos_bias_m", "nlos_tail_mean_m", "launch",
           "launch_elevation_deg", "margin_m", "crater", "bogus"]


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(_FIELDS), _ANY, max_size=4),
       st.sampled_from(["crater", "ridge", "rough", None]))
def test_any_terrain_table_validates_or_is_one_clear_error(table, kind):
    """Whatever a [terrain] table holds, the scenario validates or raises one ConfigError
    whose every line names the file and a terrain field."""
    if kind is not None:
        table.setdefault("kind", kind)
    doc = {"rover": {"waypoints_m": [[10.0, 0.0]]}, "terrain": table}
    try:
        validate_mapping(Scenario, doc, "s.toml")
    except ConfigError as exc:
        lines = str(exc).splitlines()
        assert lines and all(line.startswith("s.toml") and "terrain" in line for line in lines)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 5.0))
def test_raising_both_antennas_never_blocks_a_visible_link(seed, lift_m):
    """Line of sight is monotone in antenna height: lifting both ends of every segment by
    the same amount keeps each visible pair visible (the same samples, each higher)."""
    rng = np.random.default_rng(seed)
    t = rough(rng, (-20.0, 20.0, -20.0, 20.0), 1.0, rms_height_m=2.0, correlation_length_m=3.0)
    xy = rng.uniform(-19.0, 19.0, (50, 2, 2))
    z = t.height(xy) + rng.uniform(0.0, 2.0, (50, 2))
    a, b = np.column_stack([xy[:, 0], z[:, 0]]), np.column_stack([xy[:, 1], z[:, 1]])
    seen = t.line_of_sight(a, b)
    lifted = t.line_of_sight(a + [0.0, 0.0, lift_m], b + [0.0, 0.0, lift_m])
    assert not (seen & ~lifted).any()
