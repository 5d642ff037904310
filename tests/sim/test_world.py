"""Road geometry, the vehicle model, the human driver and the renderer's contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from invehicle.camera.calib import load_camera_calib
from invehicle.sim.render import FrameState, Renderer
from invehicle.sim.road import SAMPLE_M, RoadParams, generate_road, random_layout
from invehicle.sim.scene import build_scene
from invehicle.sim.vehicle import Vehicle, VehicleParams, driver_torque
from invehicle.sim.world import World, road_length_for


@pytest.mark.parametrize("seed", range(6))
def test_road_radii_and_continuity(seed):
    rng = np.random.default_rng(seed)
    road = generate_road(rng, 8000.0, random_layout(rng))
    params = RoadParams()
    assert road.length >= 8000.0
    kappa = np.abs(road.kappa)
    assert kappa.max() <= 1.0 / params.min_radius_m + 1e-9
    assert np.abs(np.diff(road.heading)).max() < 1.0 / params.min_radius_m * SAMPLE_M + 1e-6
    steps = np.hypot(np.diff(road.x), np.diff(road.y))
    assert steps == pytest.approx(np.full_like(steps, SAMPLE_M), rel=1e-3)


def test_roads_have_straights_curves_and_s_bends_across_seeds():
    sharp = gentle = s_bends = 0
    straight = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        road = generate_road(rng, 5000.0, random_layout(rng))
        k = road.kappa
        sharp += int((np.abs(k) > 1 / 80).any())
        gentle += int(((np.abs(k) > 1 / 1000) & (np.abs(k) < 1 / 400)).any())
        signs = np.sign(k[np.abs(k) > 1e-4])
        s_bends += int((np.diff(signs) != 0).any())
        straight.append((np.abs(k) < 1e-9).mean())
    assert sharp >= 5 and gentle >= 10 and s_bends >= 10
    assert min(straight) > 0.05 and np.mean(straight) > 0.2


def test_frenet_round_trip():
    rng = np.random.default_rng(3)
    road = generate_road(rng, 3000.0, random_layout(rng))
    for s, d in ((100.0, -1.8), (777.7, 2.4), (2500.0, -5.0)):
        x, y = road.to_world(s, d)
        s2, d2 = road.to_frenet(float(x), float(y), s + 20.0)
        assert s2 == pytest.approx(s, abs=0.05) and d2 == pytest.approx(d, abs=0.02)


def test_lane_layout_is_about_3_7_m_and_varies_by_seed():
    layouts = {random_layout(np.random.default_rng(s)) for s in range(30)}
    assert all(3.4 <= lay.lane_width_m <= 3.9 for lay in layouts)
    assert {lay.lanes_ours for lay in layouts} == {1, 2}
    assert all(lay.ego_offset < 0 for lay in layouts)  # right-hand traffic


def test_bicycle_model_turns_with_the_mkz_geometry():
    p = VehicleParams()
    assert p.wheelbase_m == pytest.approx(2.85) and p.steer_ratio == pytest.approx(14.8)
    car = Vehicle(p, 0.0, 0.0, 0.0, 10.0)
    car.column.angle = 14.8 * 5.0  # 5 degrees at the road wheels, to the left
    for _ in range(100):
        car.step(0.01, 0.0)
    expected = 10.0 * math.tan(math.radians(5.0)) / 2.85 * 1.0
    assert car.yaw == pytest.approx(expected, rel=1e-6)
    assert car.y > 0  # positive angle = left
    assert driver_torque(car, True, 0.0, 0.0) > 0.5  # holding a left curve: positive torque
    assert abs(driver_torque(car, False, 0.0, 0.0)) < 0.1  # hands off


def test_actuator_rate_limit_and_lag():
    car = Vehicle(VehicleParams(), 0.0, 0.0, 0.0, 10.0)
    col = car.column
    for _ in range(10):  # 0.1 s towards +400 deg at 100 deg/s
        col.step(400.0, 0.01, 0.06, 100.0, 1e5, 500.0)
    assert col.angle == pytest.approx(10.0, abs=0.5) and col.limiting_rate
    col.step(900.0, 0.01, 0.06, 100.0, 1e5, 500.0)
    assert col.limiting_value


def test_human_driver_keeps_the_lane_and_slows_for_curves():
    world = World(seed=5, duration_s=120.0)
    offsets, speeds, kappas = [], [], []
    for _ in range(9000):
        world.step()
        t = world.truth()
        offsets.append(t.offset)
        speeds.append(t.speed)
        kappas.append(abs(t.curvature))
    offsets, speeds, kappas = map(np.asarray, (offsets, speeds, kappas))
    assert np.abs(offsets).max() < 1.0
    assert 0.03 < np.abs(offsets).mean() < 0.5  # imperfect, as people are
    lat = speeds ** 2 * kappas
    assert lat.max() < 3.6  # ISO 11270-ish lateral limit: the driver slowed down


def _state(world: World, index: int = 0) -> FrameState:
    return world.frame_state(index)


@pytest.mark.parametrize("size", [(640, 480), (320, 240)])
def test_frames_match_the_calibrated_size_and_are_deterministic(size):
    calib = load_camera_calib().scaled(*size)
    world = World(seed=2, duration_s=30.0)
    for _ in range(200):
        world.step()
    state = _state(world, 40)
    a = Renderer(world.scene, calib).render(state)
    b = Renderer(build_scene(2, road_length_for(30.0), 30.0), calib).render(state)
    assert a.shape == (size[1], size[0], 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    sky, road = a[: size[1] // 4].mean(), a[-size[1] // 6:, size[0] // 3: 2 * size[0] // 3]
    assert sky > road.mean()  # daylight sky above a darker road
    assert a.std() > 20


def test_tunnels_are_dark_inside_and_exposure_adapts():
    for seed in range(40):
        world = World(seed=seed, duration_s=120.0)
        tunnels = [t for t in world.scene.tunnels if t.kind == "tunnel" and t.s1 - t.s0 > 150]
        if tunnels:
            break
    else:
        pytest.fail("no seed in 0..39 has a tunnel")
    tunnel = tunnels[0]
    renderer = Renderer(world.scene, load_camera_calib().scaled(320, 240))
    road, lay = world.scene.road, world.scene.layout

    def frame_at(s: float, gain: float) -> np.ndarray:
        x, y = road.to_world(s, lay.ego_offset)
        state = FrameState(0, float(x), float(y), float(road.sample(s)[2]), s,
                           world.scene.light.at(0.0), gain)
        return renderer.render(state)

    outside = frame_at(tunnel.s0 - 400.0, 1.0).mean()
    entering = frame_at(tunnel.s0 + 30.0, 1.0).mean()  # exposure still set for daylight
    adapted = frame_at(tunnel.s0 + 30.0, 3.5).mean()
    assert entering < 0.6 * outside
    assert adapted > 1.5 * entering
