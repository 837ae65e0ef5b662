"""Point clouds, the 3D semantic distribution map (EMA, disagreement, coverage, 2D projections)
and instance painting, on hand-built frames with hand-computed answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from curator.categories import CATEGORY_IDS, NUM_CLASSES, NUM_CLASSES_WITH_BG
from curator.geometry import Intrinsics, camera_to_world, intrinsics_from_hfov, unproject_depth
from curator.mapping import (
    SemanticVoxelMap,
    decode_masks,
    dense_from_instances,
    encode_mask,
    map_memory_bytes,
    point_cloud,
)
from curator.mapping.voxel_map import MapGrid

CHAIR, COUCH, PLANT = CATEGORY_IDS["chair"], CATEGORY_IDS["couch"], CATEGORY_IDS["potted_plant"]
EPS_KL = math.log((1 + 1e-6) / 1e-6)  # KL(one-hot a || one-hot b) with the map's eps


def one_hot(cat: int, h: int, w: int) -> torch.Tensor:
    """(1, C+1, H, W) per-pixel distribution: every pixel is category ``cat`` (0 = background)."""
    d = torch.zeros(1, NUM_CLASSES_WITH_BG, h, w)
    d[0, cat] = 1.0
    return d


def pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0, height: float = 1.0, pitch: float = 0.0) -> torch.Tensor:
    return torch.tensor(camera_to_world(x, y, yaw, height, pitch), dtype=torch.float32)[None]


# A narrow camera: a 2 x 2 image at ~1 m lands in a single voxel (camera y = 0.05, a voxel centre).
TINY = Intrinsics(fx=1000.0, fy=1000.0, cx=1.0, cy=1.0, width=2, height=2)
TINY_POSE = dict(y=0.05)
# Looking straight down from 1 m: a 10 x 10 image of the floor hits 10 x 10 cell centres.
DOWN = Intrinsics(fx=10.0, fy=10.0, cx=5.0, cy=5.0, width=10, height=10)


# ----------------------------------------------------------------------------- point clouds


def test_point_cloud_matches_numpy_reference_with_pitch_and_invalid_depth():
    rng = np.random.default_rng(0)
    K = intrinsics_from_hfov(16, 12, 79.0)
    depth = rng.uniform(0.3, 6.0, size=(12, 16)).astype(np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2], depth[3, 3] = 0.0, np.nan, np.inf, 9.0
    T = camera_to_world(1.5, -2.0, 0.7, 0.88, math.radians(-20))
    ref = unproject_depth(depth, K, T).reshape(-1, 3)
    pts, valid = point_cloud(torch.from_numpy(depth)[None], K, torch.tensor(T)[None], max_depth_m=8.0)
    expected_valid = np.isfinite(ref).all(1) & (depth.reshape(-1) <= 8.0)
    assert valid[0].numpy().tolist() == expected_valid.tolist()
    np.testing.assert_allclose(pts[0].numpy()[expected_valid], ref[expected_valid], atol=1e-5)


def test_point_cloud_batched_intrinsics_per_env():
    K1, K2 = intrinsics_from_hfov(8, 6, 60.0), intrinsics_from_hfov(8, 6, 90.0)
    depth = torch.full((2, 6, 8), 2.0)
    T = np.stack([camera_to_world(0, 0, 0, 1.0), camera_to_world(1, 1, 1.0, 1.2, -0.3)])
    k = torch.tensor([[K1.fx, K1.fy, K1.cx, K1.cy], [K2.fx, K2.fy, K2.cx, K2.cy]])
    pts, valid = point_cloud(depth, k, torch.tensor(T))
    assert valid.all()
    for b, K in enumerate((K1, K2)):
        ref = unproject_depth(depth[b].numpy(), K, T[b]).reshape(-1, 3)
        np.testing.assert_allclose(pts[b].numpy(), ref, atol=1e-5)


# ----------------------------------------------------------------------------- voxels


def test_voxel_rows_agree_with_point_cloud():
    """The map's fused transform gives the voxels of point_cloud's points (pitch, yaw, origins)."""
    gen = torch.Generator().manual_seed(1)
    K = intrinsics_from_hfov(16, 12, 79.0)
    depth = torch.rand(2, 12, 16, generator=gen) * 8 + 0.2
    depth[0, 0, :4] = 0.0
    poses = torch.cat([pose(1.0, 2.0, 0.4, 0.88, -0.3), pose(-3.0, 0.5, 2.5, 1.2, 0.2)])
    vmap = SemanticVoxelMap(2, size_m=10.0, height_m=2.0, max_depth_m=6.0)
    vmap.reset(origins_xy=torch.tensor([[1.0, 2.0], [-2.0, 0.0]]))
    rows, inside = vmap.voxel_rows(depth, poses, K)
    pts, valid = point_cloud(depth, K, poses, max_depth_m=6.0)
    corner = torch.tensor([[-4.0, -3.0, -0.05], [-7.0, -5.0, -0.05]])
    idx = torch.floor((pts - corner[:, None]) / 0.1).long()
    dims = torch.tensor([100, 100, 20])
    want_inside = valid & ((idx >= 0) & (idx < dims)).all(-1)
    assert torch.equal(inside, want_inside) and 0 < int(inside.sum()) < inside.numel()
    want = torch.arange(2)[:, None] * vmap.grid.num_voxels + (idx[..., 0] * 100 + idx[..., 1]) * 20 + idx[..., 2]
    assert torch.equal(rows.reshape(2, -1)[inside].long(), want[inside])



def test_plane_at_known_depth_lands_in_right_voxels():
    """Camera at 1 m looking +x at a wall 2.05 m away: every point in voxel layer ix = 140."""
    K = intrinsics_from_hfov(20, 10, 90.0)  # fx = 10, 0.205 m between pixel rays at 2.05 m
    vmap = SemanticVoxelMap(1)
    m = vmap.update(torch.full((1, 10, 20), 2.05), one_hot(CHAIR, 10, 20), pose(), K)
    explored = vmap.explored(0)
    ix, iy, iz = explored.nonzero().unbind(1)
    # x = 2.05 -> floor((2.05 + 12) / 0.1) = 140.
    assert set(ix.tolist()) == {140}
    # Pixel column u sees y = -(u + 0.5 - 10) / 10 * 2.05; row v sees z = 1 - (v + 0.5 - 5) / 10 * 2.05.
    u, v = np.arange(20) + 0.5, np.arange(10) + 0.5
    want_iy = {int(math.floor((-(uu - 10) / 10 * 2.05 + 12) / 0.1)) for uu in u}
    want_iz = {int(math.floor((1 - (vv - 5) / 10 * 2.05 + 0.05) / 0.1)) for vv in v}
    assert set(iy.tolist()) == want_iy and set(iz.tolist()) == want_iz
    assert int(m.observed_voxels[0]) == len(want_iy) * len(want_iz) == 200
    # The voxels carry the pixels' distribution; unexplored voxels stay zero.
    cls = vmap.classes(0)
    assert torch.all(cls[explored][:, CHAIR - 1] == 1.0)
    assert cls[~explored].abs().sum() == 0
    assert float(m.disagreement[0]) == 0.0 and int(m.overlap_voxels[0]) == 0


def test_invalid_depth_is_ignored():
    vmap = SemanticVoxelMap(1, max_depth_m=5.0)
    depth = torch.tensor([[[0.0, float("nan")], [float("inf"), 7.0]]])  # none valid
    m = vmap.update(depth, one_hot(CHAIR, 2, 2), pose(**TINY_POSE), TINY)
    assert int(m.valid_points[0]) == 0 and int(m.observed_voxels[0]) == 0
    assert not vmap.explored(0).any() and float(m.coverage_m2[0]) == 0.0
    depth[0, 0, 0] = 1.05
    m = vmap.update(depth, one_hot(CHAIR, 2, 2), pose(**TINY_POSE), TINY)
    assert int(m.valid_points[0]) == 1 and int(vmap.explored(0).sum()) == 1


def test_points_outside_the_map_are_dropped():
    vmap = SemanticVoxelMap(1, size_m=4.0, height_m=2.0)
    m = vmap.update(torch.full((1, 2, 2), 3.05), one_hot(CHAIR, 2, 2), pose(**TINY_POSE), TINY)  # x = 3.05 > 2
    assert int(m.valid_points[0]) == 0 and not vmap.explored(0).any()


def test_mean_of_points_in_a_voxel():
    """m_t is the mean distribution of the points in a voxel: half chair, half couch pixels."""
    vmap = SemanticVoxelMap(1)
    probs = torch.zeros(1, NUM_CLASSES_WITH_BG, 2, 2)
    probs[0, CHAIR, :, 0] = 1.0
    probs[0, COUCH, :, 1] = 1.0
    vmap.update(torch.full((1, 2, 2), 1.05), probs, pose(**TINY_POSE), TINY)
    (voxel,) = vmap.classes(0)[vmap.explored(0)]
    assert voxel[CHAIR - 1] == pytest.approx(0.5) and voxel[COUCH - 1] == pytest.approx(0.5)


def _probs(**cats: float) -> torch.Tensor:
    """(1, C+1, 2, 2): every pixel has this distribution (keywords: category names, rest background)."""
    p = torch.zeros(1, NUM_CLASSES_WITH_BG, 2, 2)
    for name, value in cats.items():
        p[0, CATEGORY_IDS[name]] = value
    p[0, 0] = 1.0 - p[0, 1:].sum(0)
    return p


def test_ema_over_three_frames():
    """M1 = m1; M2 = 0.3 M1 + 0.7 m2; M3 = 0.3 M2 + 0.7 m3 (lambda = 0.3)."""
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 2, 2), 1.05)
    frames = [_probs(chair=1.0), _probs(couch=1.0), _probs(chair=0.5, couch=0.5)]
    expected = [(1.0, 0.0), (0.3, 0.7), (0.3 * 0.3 + 0.7 * 0.5, 0.3 * 0.7 + 0.7 * 0.5)]  # (0.44, 0.56) last
    for probs, (chair, couch) in zip(frames, expected):
        vmap.update(depth, probs, pose(**TINY_POSE), TINY)
        (voxel,) = vmap.classes(0)[vmap.explored(0)]
        assert voxel[CHAIR - 1].item() == pytest.approx(chair, abs=1e-6)
        assert voxel[COUCH - 1].item() == pytest.approx(couch, abs=1e-6)
    assert expected[2] == pytest.approx((0.44, 0.56))


def test_ema_keeps_background_share():
    """Background is 1 - sum of the category channels, and the EMA preserves that."""
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 2, 2), 1.05)
    vmap.update(depth, _probs(chair=0.6), pose(**TINY_POSE), TINY)  # background 0.4
    vmap.update(depth, _probs(), pose(**TINY_POSE), TINY)  # pure background
    (voxel,) = vmap.classes(0)[vmap.explored(0)]
    assert voxel[CHAIR - 1].item() == pytest.approx(0.3 * 0.6)
    assert 1 - voxel.sum().item() == pytest.approx(0.3 * 0.4 + 0.7)


def test_consistent_views_zero_disagreement_contradicting_view_positive():
    K = intrinsics_from_hfov(8, 6, 60.0)
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 6, 8), 2.05)
    first = vmap.update(depth, one_hot(CHAIR, 6, 8), pose(), K)
    assert float(first.disagreement[0]) == 0.0  # nothing seen before
    again = vmap.update(depth, one_hot(CHAIR, 6, 8), pose(), K)
    assert float(again.disagreement[0]) == 0.0 and int(again.overlap_voxels[0]) == int(first.observed_voxels[0])
    # A different viewpoint (moved 0.3 m sideways, same wall) that agrees: still zero.
    side = vmap.update(depth, one_hot(CHAIR, 6, 8), pose(y=0.3), K)
    assert int(side.overlap_voxels[0]) > 0 and float(side.disagreement[0]) == 0.0
    # The same wall now called a couch: KL(couch || chair) per overlapping voxel.
    contra = vmap.update(depth, one_hot(COUCH, 6, 8), pose(), K)
    n = int(contra.overlap_voxels[0])
    assert n == int(first.observed_voxels[0])
    assert float(contra.disagreement_mean[0]) == pytest.approx(EPS_KL, rel=1e-5)
    assert float(contra.disagreement[0]) == pytest.approx(n * EPS_KL, rel=1e-5)


def test_plant_on_table_fills_other_voxels_than_the_table_but_one_2d_cell():
    """Paper Sec. 3.1: a 2D map projects a potted plant and the table under it to one place.

    A camera faces the front of a table (z < 0.75 m, background) with a plant on it (z > 0.75 m).
    The 3D map keeps them in different voxels of the same columns. Seen again from a lower
    camera (more table, less plant in view) the 3D map agrees with itself (zero disagreement)
    while the per-cell 2D distribution of the two views differs.
    """
    K = Intrinsics(fx=100.0, fy=100.0, cx=2.0, cy=20.0, width=4, height=40)
    depth = torch.full((1, 40, 4), 2.05)

    def view(cam_height: float) -> tuple[torch.Tensor, torch.Tensor]:
        z = cam_height - (torch.arange(40) + 0.5 - 20) / 100 * 2.05  # height seen by each image row
        probs = torch.zeros(1, NUM_CLASSES_WITH_BG, 40, 4)
        plant = z > 0.75
        probs[0, PLANT, plant] = 1.0
        probs[0, 0, ~plant] = 1.0
        return probs, z

    vmap = SemanticVoxelMap(1)
    high, z_high = view(1.0)
    m1 = vmap.update(depth, high, pose(height=1.0), K)
    explored, cls = vmap.explored(0), vmap.classes(0)
    voxels = explored.nonzero()
    is_plant = cls[explored][:, PLANT - 1] > 0.5
    plant_vox, table_vox = voxels[is_plant], voxels[~is_plant]
    assert len(plant_vox) and len(table_vox)
    assert set(map(tuple, plant_vox.tolist())).isdisjoint(map(tuple, table_vox.tolist()))
    assert plant_vox[:, 2].min() > table_vox[:, 2].max()  # plant voxels above table voxels
    plant_cols = set(map(tuple, plant_vox[:, :2].tolist()))
    assert plant_cols == set(map(tuple, table_vox[:, :2].tolist()))  # ... in the same 2D cells
    # The 2D projections put both in those cells: the plant wins the height max-pool.
    sem = vmap.semantic_2d()[0]
    for ix, iy in plant_cols:
        assert sem[PLANT - 1, ix, iy] == 1.0
        assert vmap.label_map_2d()[0, PLANT - 1, ix, iy]

    low, z_low = view(0.9)
    m2 = vmap.update(depth, low, pose(height=0.9), K)
    assert int(m2.overlap_voxels[0]) > 0 and float(m2.disagreement[0]) == 0.0
    # Per 2D cell the views' mean distributions differ (plant share 1st view vs 2nd view).
    share_high = float((z_high > 0.75).float().mean())
    share_low = float((z_low > 0.75).float().mean())
    assert abs(share_high - share_low) > 0.1
    assert float(m1.disagreement[0]) == 0.0


def test_coverage_gain_in_square_metres():
    """Looking down from 1 m at the floor: 10 x 10 pixels hit 10 x 10 cells = 1.00 m^2."""
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 10, 10), 1.0)
    down = dict(height=1.0, pitch=-math.pi / 2)
    m = vmap.update(depth, one_hot(0, 10, 10), pose(**down), DOWN)
    assert float(m.coverage_gain_m2[0]) == pytest.approx(1.0) and float(m.coverage_m2[0]) == pytest.approx(1.0)
    m = vmap.update(depth, one_hot(0, 10, 10), pose(**down), DOWN)
    assert float(m.coverage_gain_m2[0]) == 0.0
    m = vmap.update(depth, one_hot(0, 10, 10), pose(x=0.3, **down), DOWN)  # 3 new rows of cells
    assert float(m.coverage_gain_m2[0]) == pytest.approx(0.3) and float(m.coverage_m2[0]) == pytest.approx(1.3)
    assert float(vmap.coverage_m2()[0]) == pytest.approx(1.3)
    assert int(vmap.explored_2d()[0].sum()) == 130
    assert not vmap.obstacle_2d()[0].any()  # the floor is not an obstacle


def test_obstacles_are_observed_voxels_inside_the_height_band():
    K = intrinsics_from_hfov(20, 10, 90.0)
    vmap = SemanticVoxelMap(1)
    vmap.update(torch.full((1, 10, 20), 2.05), one_hot(0, 10, 20), pose(), K)
    dense = vmap.dense(0)
    assert dense.shape == (NUM_CLASSES + 2, 240, 240, 30)
    obstacle, explored = dense[0].bool(), dense[1].bool()
    iz = torch.arange(30)
    assert torch.equal(obstacle, explored & (iz >= 2) & (iz < 16))  # voxel centres in [0.2, 1.6) m
    assert torch.equal(vmap.obstacle_2d()[0], obstacle.any(-1))


def test_ceiling_is_not_an_obstacle():
    """Looking straight up at a ceiling 2.5 m high: explored, but no obstacle column."""
    vmap = SemanticVoxelMap(1)
    up = dict(height=1.0, pitch=math.pi / 2)
    vmap.update(torch.full((1, 10, 10), 1.5), one_hot(0, 10, 10), pose(**up), DOWN)
    assert vmap.explored_2d()[0].any() and not vmap.obstacle_2d()[0].any()


def test_label_inconsistency_counts_cells_with_two_categories():
    """Semantic Curiosity: a cell called chair, then couch, becomes inconsistent once."""
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 10, 10), 1.0)
    down = dict(height=1.0, pitch=-math.pi / 2)
    m1 = vmap.update(depth, one_hot(CHAIR, 10, 10), pose(**down), DOWN)
    assert int(m1.inconsistency_gain[0]) == 0
    m2 = vmap.update(depth, one_hot(COUCH, 10, 10), pose(**down), DOWN)
    assert int(m2.inconsistency_gain[0]) == 100 and int(m2.inconsistent_cells[0]) == 100
    m3 = vmap.update(depth, one_hot(COUCH, 10, 10), pose(**down), DOWN)
    assert int(m3.inconsistency_gain[0]) == 0 and int(m3.inconsistent_cells[0]) == 100
    # Background-dominated pixels carry no label: (bg 0.6, chair 0.4) labels nothing.
    vmap2 = SemanticVoxelMap(1)
    p = one_hot(0, 10, 10) * 0.6
    p[0, CHAIR] = 0.4
    vmap2.update(depth, p, pose(**down), DOWN)
    assert not vmap2.label_map_2d().any()


def test_batched_envs_are_independent_and_reset_per_env():
    K = intrinsics_from_hfov(8, 6, 60.0)
    depth = torch.full((2, 6, 8), 2.05)
    depth[1] = 0.0  # env 1 sees nothing this step
    probs = torch.cat([one_hot(CHAIR, 6, 8), one_hot(COUCH, 6, 8)])
    poses = torch.cat([pose(), pose(yaw=1.0)])
    vmap = SemanticVoxelMap(2)
    m = vmap.update(depth, probs, poses, K)
    assert int(m.observed_voxels[0]) > 0 and int(m.observed_voxels[1]) == 0
    assert not vmap.explored(1).any()
    depth[1] = 2.05
    m = vmap.update(depth, probs, poses, K)
    single = SemanticVoxelMap(1)
    single.update(depth[1:], probs[1:], poses[1:], K)
    assert torch.equal(vmap.explored(1), single.explored(0))
    assert torch.equal(vmap.classes(1), single.classes(0))
    vmap.reset([0], origins_xy=torch.tensor([[5.0, -3.0]]))
    assert not vmap.explored(0).any() and vmap.explored(1).any()
    assert float(vmap.coverage_m2()[0]) == 0.0 and float(vmap.coverage_m2()[1]) > 0
    assert vmap.world_to_cell(torch.tensor([[5.0, -3.0], [0.0, 0.0]])).tolist() == [[120, 120], [120, 120]]


def test_semantic_2d_is_height_max_pool_and_refreshes():
    K = intrinsics_from_hfov(20, 10, 90.0)
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 10, 20), 2.05)
    vmap.update(depth, one_hot(CHAIR, 10, 20), pose(), K)
    expected = vmap.classes(0).amax(dim=2).permute(2, 0, 1)
    assert torch.equal(vmap.semantic_2d()[0], expected)
    vmap.update(depth, one_hot(COUCH, 10, 20), pose(), K)  # chair 0.3, couch 0.7
    sem = vmap.semantic_2d()[0]
    assert torch.equal(sem, vmap.classes(0).amax(dim=2).permute(2, 0, 1))
    assert sem[COUCH - 1].max().item() == pytest.approx(0.7)


def test_uncertainty_2d_is_the_largest_voxel_u_of_each_column():
    K = intrinsics_from_hfov(20, 10, 90.0)
    vmap = SemanticVoxelMap(1)
    depth = torch.full((1, 10, 20), 2.05)
    vmap.update(depth, one_hot(CHAIR, 10, 20), pose(), K)
    assert float(vmap.uncertainty_2d().max()) == 0.0  # one class seen: nothing to confuse
    vmap.update(depth, one_hot(COUCH, 10, 20), pose(), K)  # chair 0.3, couch 0.7 in the seen voxels
    u = vmap.uncertainty_2d()[0]
    expected = torch.topk(vmap.classes(0).float(), 2, dim=-1).values[..., 1].amax(dim=2)
    assert torch.equal(u, expected)
    assert u.max().item() == pytest.approx(0.3)
    assert int((u > 0).sum()) == int(vmap.explored_2d()[0].logical_and(vmap.semantic_2d()[0].amax(0) > 0).sum())
    vmap.reset()
    assert float(vmap.uncertainty_2d().max()) == 0.0


def test_float16_storage_matches_float32():
    K = intrinsics_from_hfov(8, 6, 60.0)
    depth = torch.full((1, 6, 8), 2.05)
    a, b = SemanticVoxelMap(1), SemanticVoxelMap(1, storage_dtype=torch.float16)
    for cat in (CHAIR, COUCH, CHAIR):
        ma = a.update(depth, one_hot(cat, 6, 8), pose(), K)
        mb = b.update(depth, one_hot(cat, 6, 8), pose(), K)
    assert torch.allclose(a.classes(0).float(), b.classes(0).float(), atol=1e-3)
    assert float(mb.disagreement_mean[0]) == pytest.approx(float(ma.disagreement_mean[0]), rel=1e-3)


def test_export_sparse_round_trip():
    K = intrinsics_from_hfov(8, 6, 60.0)
    vmap = SemanticVoxelMap(1)
    vmap.update(torch.full((1, 6, 8), 2.05), one_hot(PLANT, 6, 8), pose(), K)
    out = vmap.export_sparse(0)
    explored = vmap.explored(0)
    assert out["voxel_index"].shape == (int(explored.sum()), 3)
    assert np.all(out["class_probs"][:, PLANT - 1] == 1.0)
    assert out["semantic_2d"].shape == (NUM_CLASSES, 240, 240)
    assert out["corner"].tolist() == pytest.approx([-12.0, -12.0, -0.05])


def test_memory_of_a_24x24x3_house():
    mem = map_memory_bytes(MapGrid(24.0, 3.0, 0.10))
    assert MapGrid().num_voxels == 240 * 240 * 30
    assert mem["paper_dense_float32"] == 8 * 1_728_000 * 4  # 55.3 MB
    assert mem["total"] < 46e6
    assert map_memory_bytes(storage_dtype=torch.float16)["total"] < 25e6


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    K = intrinsics_from_hfov(16, 12, 79.0)
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 12, 16, generator=gen) * 4 + 0.5
    probs = torch.softmax(torch.randn(2, NUM_CLASSES_WITH_BG, 12, 16, generator=gen) * 3, 1)
    poses = torch.cat([pose(), pose(x=0.2, yaw=0.3, pitch=-0.2)])
    cpu, gpu = SemanticVoxelMap(2), SemanticVoxelMap(2, device="cuda")
    for _ in range(2):
        mc, mg = cpu.update(depth, probs, poses, K), gpu.update(depth, probs, poses, K)
    assert torch.equal(cpu.explored(1), gpu.explored(1).cpu())
    assert torch.allclose(cpu.classes(1), gpu.classes(1).cpu(), atol=1e-5)
    assert torch.allclose(mc.disagreement, mg.disagreement.cpu(), rtol=1e-3, atol=1e-5)


# ----------------------------------------------------------------------------- painting


def test_dense_from_instances_background_masks_and_overlap():
    masks = torch.zeros(2, 3, 4, dtype=torch.bool)
    masks[0, :, :2] = True  # left half
    masks[1, :, 1:3] = True  # middle, overlaps column 1
    probs = torch.zeros(2, NUM_CLASSES_WITH_BG)
    probs[0, CHAIR], probs[0, 0] = 0.9, 0.1
    probs[1, COUCH], probs[1, 0] = 0.6, 0.4
    dense = dense_from_instances(masks, probs, 3, 4)
    assert dense.shape == (NUM_CLASSES_WITH_BG, 3, 4)
    assert torch.allclose(dense.sum(0), torch.ones(3, 4))
    assert torch.all(dense[:, :, 3] == one_hot(0, 3, 1)[0, :, :, 0])  # no mask: background
    assert torch.all(dense[CHAIR, :, :2] == 0.9)  # chair (0.9) beats couch (0.6) on column 1
    assert torch.all(dense[COUCH, :, 2] == 0.6)
    flipped = dense_from_instances(masks, probs, 3, 4, scores=torch.tensor([0.1, 0.8]))
    assert torch.all(flipped[COUCH, :, 1] == 0.6)
    empty = dense_from_instances(torch.zeros(0, 3, 4, dtype=torch.bool), torch.zeros(0, NUM_CLASSES_WITH_BG), 3, 4)
    assert torch.equal(empty, one_hot(0, 3, 4)[0])


def test_rle_round_trip():
    mask = np.zeros((5, 7), dtype=bool)
    mask[1:4, 2:6] = True
    decoded = decode_masks([encode_mask(mask), encode_mask(~mask)], 5, 7)
    assert decoded.shape == (2, 5, 7) and np.array_equal(decoded[0], mask) and np.array_equal(decoded[1], ~mask)
    assert decode_masks([], 5, 7).shape == (0, 5, 7)


def _paint_by_ranking(masks, probs, scores):
    """The painting rule spelled out pixel by pixel: the covering instance of highest score wins,
    ties to the lower index; no cover: background."""
    n, h, w = masks.shape
    dense = np.zeros((probs.shape[1], h, w), np.float32)
    dense[0] = 1.0
    for y in range(h):
        for x in range(w):
            cover = [i for i in range(n) if masks[i, y, x]]
            if cover:
                best = min(cover, key=lambda i: (-scores[i], i))
                dense[:, y, x] = probs[best]
    return dense


def test_dense_from_instances_equals_the_painting_rule_bit_for_bit():
    rng = np.random.default_rng(3)
    for trial in range(30):
        n = int(rng.integers(1, 6))
        masks = rng.random((n, 9, 11)) < 0.45
        probs = rng.random((n, 7)).astype(np.float32)
        probs /= probs.sum(axis=1, keepdims=True)
        scores = np.round(probs[:, 1:].max(axis=1), 1) if trial % 2 else probs[:, 1:].max(axis=1)  # ties too
        got = dense_from_instances(masks, probs, 9, 11, scores=scores if trial % 2 else None).numpy()
        assert np.array_equal(got, _paint_by_ranking(masks, probs, scores))
