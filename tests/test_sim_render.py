"""Renderer: depth against known geometry, determinism, ids vs 3D boxes, culling, EGL errors."""

from __future__ import annotations

import numpy as np
import pytest

from curator.geometry import camera_to_world, intrinsics_from_hfov, unproject_depth
from curator.sim.house import load_house
from curator.sim.materials import Material, Pattern
from curator.sim.mesh import MeshBuilder
from curator.sim.render import RenderError, Renderer, shared_renderer
from curator.sim.scene import Light, Scene

W, H = 160, 120
K = intrinsics_from_hfov(W, H, 79.0)


def box_room(box_size: float = 0.5, box_center=(2.0, 0.0)) -> Scene:
    """A 10 m x 10 m room centred on the origin, walls 2.5 m high, one box (id 1) on the floor."""
    b = MeshBuilder()
    grey = Material((0.5, 0.5, 0.5), (0.4, 0.4, 0.4), Pattern.TILES, 2.0)
    b.quad(np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]]), grey)
    b.quad(np.array([[-5, -5, 2.5], [-5, 5, 2.5], [5, 5, 2.5], [5, -5, 2.5]]), grey)
    for c, s in (((5.05, 0, 1.25), (0.1, 10.2, 2.5)), ((-5.05, 0, 1.25), (0.1, 10.2, 2.5)), ((0, 5.05, 1.25), (10.2, 0.1, 2.5)), ((0, -5.05, 1.25), (10.2, 0.1, 2.5))):
        b.box(s, c, grey)
    room = b.build(0)
    obj = MeshBuilder().box((box_size,) * 3, (box_center[0], box_center[1], box_size / 2), Material((0.8, 0.2, 0.2))).build(1)
    from curator.sim.mesh import Mesh

    mesh = Mesh.concat([room, obj])
    return Scene(f"box-room-{box_size}-{box_center}", mesh, np.zeros((200, 200), np.float32), np.zeros((200, 200), np.float32), (-5.0, -5.0), 0.05, [(0.3, 0.3, 0.3)], [[Light((0, 0, 2.3), (1, 1, 1))]])


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return shared_renderer(W, H, 16)


def test_depth_of_a_wall_at_a_known_distance(renderer):
    # camera 1 m above the floor at x = 2, facing +x: the wall's face is at x = 5 -> 3 m of z-depth
    scene = box_room(box_center=(-3.0, 0.0))
    out = renderer.render([scene], [camera_to_world(2.0, 0.0, 0.0, 1.0)], K)
    centre = out.depth[0, H // 2 - 10 : H // 2 + 10, W // 2 - 10 : W // 2 + 10]
    np.testing.assert_allclose(centre, 3.0, atol=2e-3)  # z-depth is constant on a fronto-parallel wall
    assert np.all(out.ids[0, H // 2 - 10 : H // 2 + 10] == 0)


def test_depth_and_footprint_of_a_box_of_known_size(renderer):
    size, dist = 0.5, 2.0  # box centred 2 m ahead of the camera, camera at the box's mid height
    scene = box_room(box_size=size, box_center=(dist, 0.0))
    out = renderer.render([scene], [camera_to_world(0.0, 0.0, 0.0, size / 2)], K)
    mask = out.ids[0] == 1
    z_front = dist - size / 2
    np.testing.assert_allclose(out.depth[0][mask].min(), z_front, atol=2e-3)
    np.testing.assert_allclose(np.median(out.depth[0][mask]), z_front, atol=2e-3)  # only the front face is seen
    cols = np.nonzero(mask.any(axis=0))[0]
    rows = np.nonzero(mask.any(axis=1))[0]
    expect = K.fx * size / z_front  # projected width of the front face in pixels
    assert abs((cols[-1] - cols[0] + 1) - expect) <= 1.5
    assert abs((rows[-1] - rows[0] + 1) - expect) <= 1.5
    assert abs((cols[0] + cols[-1] + 1) / 2 - K.cx) <= 1.0  # centred


def test_same_views_render_bit_identical_and_batch_matches_single(renderer):
    house = load_house("train-0000")
    rng = np.random.default_rng(0)
    pts = house.topdown.navigable_points(rng, 5)
    poses = [camera_to_world(x, y, float(a), 0.88) for (x, y), a in zip(pts, rng.uniform(-3, 3, 5))]
    a = renderer.render([house.scene] * 5, poses, K, sensor_noise=0.01, noise_seeds=[1, 2, 3, 4, 5])
    b = renderer.render([house.scene] * 5, poses, K, sensor_noise=0.01, noise_seeds=[1, 2, 3, 4, 5])
    single = renderer.render([house.scene], poses[3:4], K, sensor_noise=0.01, noise_seeds=[4])
    for f in ("rgb", "depth", "ids"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    # another tile of the framebuffer: float rounding in the rasterizer changes a rare pixel slightly
    assert np.array_equal(a.ids[3], single.ids[0])
    np.testing.assert_allclose(a.depth[3], single.depth[0], atol=1e-4)
    d = np.abs(a.rgb[3].astype(int) - single.rgb[0])
    assert (d > 2).mean() < 1e-3 and d.max() <= 16


def test_instance_pixels_lie_in_their_3d_boxes_and_ids_match_the_table(renderer):
    house = load_house("val-0002")
    rng = np.random.default_rng(1)
    pts = house.topdown.navigable_points(rng, 16)
    poses = [camera_to_world(x, y, float(a), 0.88) for (x, y), a in zip(pts, rng.uniform(-3, 3, 16))]
    out = renderer.render([house.scene] * 16, poses, K)
    n_checked = 0
    for k in range(16):
        ids = out.ids[k]
        assert set(np.unique(ids)) <= {0} | {i.instance_id for i in house.instances}
        pts3 = unproject_depth(out.depth[k], K, poses[k])
        for iid in np.unique(ids[ids > 0]):
            inst = house.instance(int(iid))
            p = pts3[ids == iid]
            inside = np.all((p >= inst.box_min - 0.02) & (p <= inst.box_max + 0.02), axis=1)
            assert inside.mean() > 0.99, (inst.kind, inside.mean())
            n_checked += 1
    assert n_checked >= 10
    cats = house.categories()
    assert all(house.instance(i).category_id == c and 1 <= c <= 6 for i, c in cats.items())
    assert {i.category_id for i in house.instances if i.instance_id not in cats} == {0}  # distractors, all background


def test_portal_culling_hides_nothing_visible(renderer):
    house = load_house("train-0001")
    full = Scene(**{**house.scene.__dict__, "key": "train-0001-unculled", "chunks": []})
    rng = np.random.default_rng(2)
    pts = house.topdown.navigable_points(rng, 16)
    poses = [camera_to_world(x, y, float(a), 0.88) for (x, y), a in zip(pts, rng.uniform(-3, 3, 16))]
    culled = renderer.render([house.scene] * 16, poses, K)
    everything = renderer.render([full] * 16, poses, K)
    assert (culled.ids != everything.ids).mean() < 1e-4
    assert (np.abs(culled.depth - everything.depth) > 1e-3).mean() < 1e-4


def test_missing_egl_names_the_packages(monkeypatch):
    import moderngl

    import curator.sim.render as render

    def boom(**_: object) -> None:
        raise RuntimeError("libEGL.so.1: cannot open shared object file")

    monkeypatch.setattr(render, "_CONTEXT", None)
    monkeypatch.setattr(moderngl, "create_context", boom)
    with pytest.raises(RenderError, match="apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"):
        render.gl_context()
