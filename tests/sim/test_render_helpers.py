"""The renderer's fast helpers give numpy's own answers: frames are training data, so a
speed-up must not move a bit (tools/render_digest.py checks whole frames; these check the
pieces on inputs the drives may never reach)."""

from __future__ import annotations

import numpy as np

from invehicle.sim.arrays import geomspace, linspace
from invehicle.sim.clip import clip_near, clip_near_rows
from invehicle.sim.project import NEAR_M
from invehicle.sim.scene import Props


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
