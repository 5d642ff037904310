"""The renderer's fast helpers give numpy's own answers: frames are training data, so a
speed-up must not move a bit (tools/render_digest.py checks whole frames; these check the
pieces on inputs the drives may never reach)."""

from __future__ import annotations

import math

import numpy as np

from invehicle.sim.arrays import geomspace, linspace
from invehicle.sim.clip import clip_near, clip_near_rows
from invehicle.sim.project import NEAR_M
from invehicle.sim.scene import Props, build_scene


def _loop_clip(xc, yc, zc):
    """The renderer's former clipper: a loop over numpy scalars."""
    out_x, out_y, out_z = [], [], []
    n = len(zc)
    for i in range(n):
        j = (i + 1) % n
        zi, zj = zc[i], zc[j]
        if zi >= NEAR_M:
            out_x.append(xc[i]), out_y.append(yc[i]), out_z.append(zi)
        if (zi >= NEAR_M) != (zj >= NEAR_M):
            f = (NEAR_M - zi) / (zj - zi)
            out_x.append(xc[i] + f * (xc[j] - xc[i]))
            out_y.append(yc[i] + f * (yc[j] - yc[i]))
            out_z.append(NEAR_M)
    return np.array(out_x), np.array(out_y), np.array(out_z)


def test_linspace_and_geomspace_are_numpys() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20000):
        a = float(rng.uniform(-500.0, 5000.0))
        b = a + float(rng.choice([rng.uniform(1e-9, 1e-3), rng.uniform(0.01, 400.0)]))
        num = int(rng.integers(2, 60))
        assert np.array_equal(linspace(a, b, num), np.linspace(a, b, num))
        if a > 0:
            assert np.array_equal(geomspace(a, b, num), np.geomspace(a, b, num))
    assert np.array_equal(linspace(3.0, 3.0, 5), np.linspace(3.0, 3.0, 5))


def test_clipping_matches_the_scalar_loop() -> None:
    rng = np.random.default_rng(1)
    for trial in range(3000):
        m, k = int(rng.integers(1, 6)), int(rng.integers(3, 14))
        x, y = rng.normal(0, 5, (m, k)), rng.normal(0, 5, (m, k))
        z = rng.normal(0.3, 2.0, (m, k))
        if trial % 3 == 0:
            z[rng.random((m, k)) < 0.3] = NEAR_M  # vertices exactly on the plane
        cx, cy, cz, counts = clip_near_rows(x, y, z, NEAR_M)
        at = 0
        for r in range(m):
            want = _loop_clip(x[r], y[r], z[r])
            n = counts[r]
            for got, exp in zip((cx[at:at + n], cy[at:at + n], cz[at:at + n]), want,
                                strict=True):
                assert np.array_equal(got, exp)
            for got, exp in zip(clip_near(x[r], y[r], z[r], NEAR_M), want, strict=True):
                assert np.array_equal(got, exp) and got.dtype == exp.dtype
            at += n


def test_props_window_is_searchsorted() -> None:
    rng = np.random.default_rng(2)
    s = np.sort(np.concatenate([rng.uniform(0.0, 3000.0, 400), [10.0, 10.0, 55.5]]))
    props = Props({"s": s})
    for a in np.concatenate([rng.uniform(-50.0, 3100.0, 2000), s[:50]]).tolist():
        b = a + 75.0
        assert props.window(a, b) == slice(int(np.searchsorted(s, a)), int(np.searchsorted(s, b)))


def test_scalar_noise_draws_are_the_array_draws() -> None:
    """render._expose draws the lens variant, row and column one by one."""
    bounds = np.array([6, 16, 16])
    for seed in (0, 7, 1000):
        for index in range(0, 5000, 7):
            a = np.random.default_rng([seed, 43, index])
            b = np.random.default_rng([seed, 43, index])
            assert a.integers(0, bounds).tolist() == [int(b.integers(6)), int(b.integers(16)),
                                                      int(b.integers(16))]


def test_to_fixed_is_the_two_step_projection() -> None:
    """to_fixed folds the fixed-point scale into its constants: the same points as
    to_pixels then fixed_grid, clamped ones and near-plane ones included."""
    from invehicle.camera.calib import load_camera_calib
    from invehicle.sim.project import PinholeCamera

    rng = np.random.default_rng(3)
    for w, h in ((640, 480), (320, 240), (200, 150)):
        cam = PinholeCamera(load_camera_calib().scaled(w, h))
        for shape in ((37,), (5, 12), (3, 4, 7)):
            xc = rng.normal(0.0, 30.0, shape) * rng.choice([1e-3, 1.0, 1e3], shape)
            yc = rng.normal(0.0, 5.0, shape)
            zc = rng.choice([-1.0, 0.01, 0.15, 0.3, 2.0, 40.0, 400.0], shape) * rng.random(shape)
            for shift_v in (0, 17 * PinholeCamera.ONE):
                want = cam.fixed_grid(*cam.to_pixels(xc, yc, zc.copy()), shift_v)
                assert np.array_equal(cam.to_fixed(xc, yc, zc.copy(), shift_v), want)


def test_the_exposure_noise_seed_is_default_rngs() -> None:
    """Renderer._noise_seed builds the SeedSequence default_rng([seed, 43, index]) does,
    from a uint32 array below 2**32 and from the list above it."""
    from invehicle.sim.render import Renderer

    class _Scene:
        seed = 0

    renderer = Renderer.__new__(Renderer)
    renderer.scene = _Scene()
    for seed in (0, 7, 2026, 2**32 - 1, 2**32, 2**40 + 3):
        renderer.scene.seed = seed
        for index in (0, 1, 999, 2**31, 2**32 - 1, 2**32 + 5):
            fast = np.random.Generator(np.random.PCG64(renderer._noise_seed(index)))
            want = np.random.default_rng([seed, 43, index])
            assert fast.integers(0, 2**62, 8).tolist() == want.integers(0, 2**62, 8).tolist()


def _camera(w: int = 320, h: int = 240):
    from invehicle.camera.calib import load_camera_calib
    from invehicle.sim.project import PinholeCamera

    return PinholeCamera(load_camera_calib().scaled(w, h))


def test_the_0d_constants_keep_the_float_arithmetic() -> None:
    """to_camera, lift and to_pixels with 0-d constants (float64 arrays) give the numbers
    of the same formulas with plain floats; float32 arrays keep the plain-float path."""
    from invehicle.sim.project import CameraPose

    cam = _camera()
    rng = np.random.default_rng(5)
    for _ in range(50):
        pose = CameraPose(*rng.uniform(-3000.0, 3000.0, 2), float(rng.uniform(-7.0, 7.0)))
        for shape in ((1,), (13,), (52, 22)):
            x = pose.x + rng.normal(0.0, 80.0, shape)
            y = pose.y + rng.normal(0.0, 80.0, shape)
            z = rng.uniform(-1.0, 12.0, shape)
            dx, dy = x - pose.x, y - pose.y
            right, ahead = dx * pose.sin - dy * pose.cos, dx * pose.cos + dy * pose.sin
            down = cam.h - z
            want = (right, down * cam.cp - ahead * cam.sp, down * cam.sp + ahead * cam.cp)
            for got, exp in zip(cam.to_camera(pose, x, y, z), want, strict=True):
                assert np.array_equal(got, exp) and got.dtype == np.float64
            xc, yc, zc = want
            inv = 1.0 / np.maximum(zc, 0.15)
            u = np.minimum(np.maximum(cam.cx + cam.fx * xc * inv, -20000.0), 20000.0)
            v = np.minimum(np.maximum(cam.cy + cam.fy * yc * inv, -20000.0), 20000.0)
            got_u, got_v = cam.to_pixels(xc, yc, zc.copy())
            assert np.array_equal(got_u, u) and np.array_equal(got_v, v)
            # a column of heights over each point (shapes that broadcast)
            heights = rng.uniform(0.0, 9.0, shape + (3,))
            zl, yl = cam.lift(ahead[..., None], cam.h - heights)
            assert np.array_equal(zl, (cam.h - heights) * cam.sp + ahead[..., None] * cam.cp)
            assert np.array_equal(yl, (cam.h - heights) * cam.cp - ahead[..., None] * cam.sp)
    x32 = np.linspace(0.0, 50.0, 7, dtype=np.float32)
    xc, _, _ = cam.to_camera(CameraPose(1.0, 2.0, 0.3), x32, x32, 0.0)
    assert xc.dtype == np.float32  # a 0-d float64 would have promoted it


def test_face_levels_are_the_per_face_sum_in_order() -> None:
    """Each face's level is sky + sun * max(0, (x sx + y sy) + z sz) on its own floats."""
    from invehicle.sim.lighting import Light
    from invehicle.sim.solid import face_levels

    rng = np.random.default_rng(6)
    normals = rng.normal(size=(40, 6, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    for _ in range(30):
        light = Light(sun_elev=float(rng.uniform(-0.1, 1.4)), sun_az=float(rng.uniform(-4, 4)),
                      sun=float(rng.uniform(0, 1)), ambient=float(rng.uniform(0.1, 0.6)),
                      dusk=0.0, haze=0.2)
        ce = math.cos(light.sun_elev)
        sx, sy = ce * math.cos(light.sun_az), ce * math.sin(light.sun_az)
        sz = math.sin(light.sun_elev)
        want = [[light.ambient * (0.62 + 0.38 * z) + light.sun * max(0.0, x * sx + y * sy + z * sz)
                 for x, y, z in solid.tolist()] for solid in normals]
        assert face_levels(normals, light) == want


def test_lit_many_is_lit_row_by_row() -> None:
    from invehicle.sim.lighting import Light, lit, lit_many

    rng = np.random.default_rng(7)
    light = Light(sun_elev=0.4, sun_az=1.0, sun=0.8, ambient=0.45, dusk=0.2, haze=0.3)
    base = rng.uniform(0.0, 300.0, (25, 3))
    haze = rng.uniform(0.0, 1.0, 25)
    for level in (0.83, np.float64(1.7), rng.uniform(0.0, 2.5, 25)):
        levels = np.broadcast_to(level, (25,))
        want = [lit(b, float(lv), light, float(h)) for b, lv, h in zip(base, levels, haze,
                                                                          strict=True)]
        assert lit_many(base, level, light, haze) == want


def test_tree_shapes_are_the_per_tree_arithmetic() -> None:
    """The trees' fixed-point shapes, computed in one array, are each tree's own sums."""
    from invehicle.sim.props import _CLUMPS, _tree_shapes

    one = 4
    rng = np.random.default_rng(8)
    n = 300
    u = rng.uniform(-400.0, 800.0, (n, 3))
    v = rng.uniform(-200.0, 500.0, (n, 3))
    u[:7, 0] = -0.0  # signed zeros and exact integers round as they did
    v[:7] = 12.0
    rp = rng.uniform(0.1, 90.0, n)
    half_w = rng.uniform(0.25, 20.0, n)
    conifer = rng.random(n) < 0.4

    def fx(value: float) -> int:
        return int(np.rint(value * one))

    for side in (-1.0, 1.0):
        shapes = _tree_shapes(u, v, rp, half_w, conifer, side)
        for k, (r, foot, top, tri, half, circles) in enumerate(shapes):
            u0, u2, v0, v1, v2 = u[k, 0], u[k, 2], v[k, 0], v[k, 1], v[k, 2]
            assert r == rp[k]
            assert foot == (fx(u0 - half_w[k]), fx(v0)) and top == (fx(u0 + half_w[k]), fx(v1))
            if conifer[k]:
                assert circles is None
                assert tri.tolist() == [[fx(u2), fx(v2)], [fx(u0 - rp[k]), fx(v1)],
                                        [fx(u0 + rp[k]), fx(v1)]]
                assert half.tolist() == [[fx(u2), fx(v2)], [fx(u0 + side * rp[k]), fx(v1)],
                                         [fx(u0), fx(v1)]]
                assert tri.dtype == half.dtype == np.int32
                continue
            want = [((fx(u0), fx(v2)), int(rp[k] * one))]
            want += [((fx(u0 + side * du * rp[k]), fx(v2 + dv * rp[k])), int(kk * rp[k] * one))
                     for du, dv, kk, _ in _CLUMPS]
            assert circles == want


def test_signs_and_bushes_tables_are_the_per_prop_arithmetic() -> None:
    """The static sign and bush tables hold the numbers the per-prop code computed."""
    from invehicle.sim.props import _BushTable, _SignTable

    scene = build_scene(11, 6000.0, 300.0)
    cam = _camera()
    g, road = scene.signs, scene.geometry
    table = _SignTable(scene)
    assert len(g["s"]) > 5
    for i in range(len(g["s"])):
        s, d, w, h, ph = (g[k][i] for k in ("s", "d", "w", "h", "post_h"))
        lat = np.array([-w / 2, w / 2, w / 2, -w / 2])
        hz = np.array([ph, ph, ph + h, ph + h])
        if int(g["colour"][i]) == 2:
            lat = np.array([0.0, w / 2, 0.0, -w / 2])
            hz = np.array([ph, ph + h / 2, ph + h, ph + h / 2])
        px, py = road.to_world(np.full(4, s), d + lat)
        assert np.array_equal(table.plate_x[i], px) and np.array_equal(table.plate_y[i], py)
        assert np.array_equal(table.plate_z[i], hz)
        assert table.post_z[i].tolist() == [0.0, ph]
        assert table.post_x[i].tolist() == [g["x"][i]] * 2
    b = scene.bushes
    bushes = _BushTable(scene, cam)
    assert np.array_equal(bushes.centre_down, cam.h - b["r"] * 0.55)
    for i in range(len(b["r"])):
        want = np.array([30.0, 80.0, 60.0]) + b["shade"][i] * np.array([30.0, 40.0, 30.0])
        assert np.array_equal(bushes.green[i], want)


def test_feet_in_view_is_each_kinds_own_projection() -> None:
    """The feet of all kinds of prop, projected together and split, are each kind's."""
    from invehicle.sim.project import CameraPose
    from invehicle.sim.props import _WINDOWS, PropPainter

    scene = build_scene(3, 6000.0, 300.0)
    cam = _camera()
    painter = PropPainter(cam, scene)
    seen = 0
    for s_cam in np.linspace(20.0, 5500.0, 120).tolist():
        x, y, heading = (float(a[0]) for a in scene.geometry.sample(np.array([s_cam])))
        pose = CameraPose(x, y, heading + 0.3 * math.sin(s_cam))
        found = painter._feet_in_view(pose, s_cam)
        for (kind, near, far), got in zip(_WINDOWS, found, strict=True):
            props = getattr(scene, kind)
            win = props.window(s_cam + near, s_cam + far)
            dx, dy = props["x"][win] - pose.x, props["y"][win] - pose.y
            ahead = dx * pose.cos + dy * pose.sin
            xc = dx * pose.sin - dy * pose.cos
            zc = ahead * cam.cp + (cam.h - 0.0) * cam.sp
            u = cam.cx + cam.fx * xc / np.maximum(zc, 1e-3)
            keep = (zc > 1.0) & (u > -0.6 * cam.width) & (u < 1.6 * cam.width)
            if not keep.any():
                assert got is None
                continue
            seen += 1
            assert got[0] is props
            assert np.array_equal(got[1], keep.nonzero()[0] + win.start)
            for a, b in zip(got[2:], (zc[keep], xc[keep], ahead[keep]), strict=True):
                assert np.array_equal(a, b)
    assert seen > 100


def test_lits_clamp_is_min_of_max() -> None:
    """lit's written-out clamp gives min(max(x, 0.0), 255.0) for every float, bit for bit."""
    from invehicle.sim.lighting import Light, lit

    light = Light(sun_elev=0.4, sun_az=1.0, sun=0.8, ambient=0.45, dusk=0.2, haze=0.3)
    tb, tg, tr = light.tint_tuple
    for value in (-math.inf, -1e300, -3.5, -0.0, 0.0, 5e-324, 1.0, 254.999, 255.0, 255.0001,
                  1e300, math.inf, math.nan):
        # a base whose blue channel comes out as ``value`` (no haze, level 1)
        got = lit((value / tb if math.isfinite(value) else value, 0.0, 0.0), 1.0, light)[0]
        want_in = (value / tb if math.isfinite(value) else value) * 1.0 * tb * 1.0 + 0.0
        want = min(max(want_in, 0.0), 255.0)
        assert (math.isnan(got) and math.isnan(want)) or (
            got == want and math.copysign(1.0, got) == math.copysign(1.0, want))
