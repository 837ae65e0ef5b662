"""Catalog images: API shape, determinism, disjoint splits, and no overlap with the houses."""

from __future__ import annotations

import numpy as np
import pytest

from curator.sim.catalog import CatalogSample, catalog_samples, catalog_scene
from curator.sim.frames import house_frames
from curator.sim.house import load_house
from curator.sim.materials import CATALOG_SEED_RANGE, HOUSE_SEED_RANGE, Pattern

SEED_COLUMN = 8  # position of the texture seed in a vertex's packed material


def test_samples_have_the_promised_shape():
    samples = list(catalog_samples(6, seed=0, width=96, height=72, context=0.0))  # product shots
    assert len(samples) == 6
    for s in samples:
        assert isinstance(s, CatalogSample)
        assert s.rgb.shape == (72, 96, 3) and s.rgb.dtype == np.uint8
        assert s.instance_ids.shape == (72, 96) and s.instance_ids.dtype == np.int32
        assert s.categories and all(1 <= c <= 6 for c in s.categories.values())
        present = set(np.unique(s.instance_ids).tolist()) - {0}
        assert present == set(s.categories)  # every labelled instance is visible and vice versa
        assert (s.instance_ids > 0).mean() > 0.03  # object-centric: objects fill a good part
        assert s.rgb.std() > 5


def test_lifestyle_shots_show_targets_among_background_furniture():
    product = list(catalog_samples(8, seed=3, width=96, height=72, context=0.0))
    lifestyle = list(catalog_samples(8, seed=3, width=96, height=72, context=1.0))
    for s in lifestyle:
        present = set(np.unique(s.instance_ids).tolist()) - {0}
        assert present == set(s.categories) and all(1 <= c <= 6 for c in s.categories.values())
        assert s.rgb.std() > 5
    with_targets = sum(bool(s.categories) for s in lifestyle)
    assert 3 <= with_targets < len(lifestyle)  # some are negatives (no target), most are not
    # further away and among other furniture: targets cover less of the picture than in product shots
    cover = [float((s.instance_ids > 0).mean()) for s in lifestyle]
    assert np.median(cover) < np.median([float((s.instance_ids > 0).mean()) for s in product])
    with pytest.raises(ValueError, match="context"):
        catalog_scene("train", 0, 0, context=1.5)


def test_home_photos_show_targets_in_catalog_homes_from_eye_height():
    from curator.sim.catalog import PHOTOS_PER_HOME

    photos = list(catalog_samples(PHOTOS_PER_HOME * 2, seed=0, width=96, height=72, context=0.0, homes=1.0))
    assert sum(bool(s.categories) for s in photos) >= len(photos) * 3 // 4  # aimed at a target: mostly visible
    for s in photos:
        assert set(s.categories) <= set(np.unique(s.instance_ids).tolist()) and all(1 <= c <= 6 for c in s.categories.values())
    scenes = [catalog_scene("train", 0, k, context=0.0, homes=1.0) for k in range(PHOTOS_PER_HOME + 1)]
    assert len({sc.key for sc, _, _ in scenes[:PHOTOS_PER_HOME]}) == 1 and scenes[-1][0].key != scenes[0][0].key
    for _, T, _ in scenes:
        assert 1.1 <= T[2, 3] <= 1.7  # a standing person's eye height (the robot's camera is at 0.88 m)
    with pytest.raises(ValueError, match="context \\+ homes"):
        catalog_scene("train", 0, 0, context=0.7, homes=0.5)


def test_same_seed_same_images_and_splits_differ():
    a = list(catalog_samples(3, seed=7, width=64, height=48))
    b = list(catalog_samples(3, seed=7, width=64, height=48))
    for x, y in zip(a, b):
        assert np.array_equal(x.rgb, y.rgb) and np.array_equal(x.instance_ids, y.instance_ids) and x.categories == y.categories
    v = list(catalog_samples(3, seed=7, width=64, height=48, split="val"))
    assert len(a) == len(b) == len(v) == 3 and all(not np.array_equal(x.rgb, y.rgb) for x, y in zip(a, v))


def test_extra_classes_label_the_other_furniture_and_leave_the_images_as_they_were():
    from curator.categories import NUM_CLASSES
    from curator.sim.catalog import EXTRA_CLASSES, PHOTOS_PER_HOME, extra_class_id

    for context, homes in ((1.0, 0.0), (0.0, 1.0)):  # lifestyle shots, home photos
        plain = list(catalog_samples(PHOTOS_PER_HOME, seed=3, width=64, height=48, context=context, homes=homes))
        extra = list(catalog_samples(PHOTOS_PER_HOME, seed=3, width=64, height=48, context=context, homes=homes, extra_classes=True))
        for a, b in zip(plain, extra):
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
            assert {i: c for i, c in b.categories.items() if c <= NUM_CLASSES} == a.categories
            assert set(np.unique(b.instance_ids).tolist()) - {0} == set(b.categories)  # labeled = visible
            assert np.array_equal(np.where(np.isin(b.instance_ids, list(a.categories)), b.instance_ids, 0), a.instance_ids)
        found = {c for s in extra for c in s.categories.values() if c > NUM_CLASSES}
        assert found and found <= set(range(NUM_CLASSES + 1, NUM_CLASSES + 1 + len(EXTRA_CLASSES))), (context, homes)
    assert len(EXTRA_CLASSES) == 16 and extra_class_id("table") == 7 and extra_class_id("nightstand") == extra_class_id("cabinet")
    with pytest.raises(KeyError, match="extra classes"):
        extra_class_id("chair")


def test_all_six_categories_are_covered():
    cats = set()
    for k in range(40):
        cats |= set(catalog_scene("train", 0, k)[2].values())
    assert cats == {1, 2, 3, 4, 5, 6}


def _textured_seeds(attrs: np.ndarray) -> np.ndarray:
    """Texture seeds of surfaces that have one (emissive lamps and a few fixed trims use 0)."""
    seeds = attrs[:, SEED_COLUMN]
    return seeds[(attrs[:, 6] != Pattern.EMISSIVE) & (seeds != 0)]


def test_catalog_instances_and_textures_never_appear_in_houses():
    cat_meshes = []
    for split in ("train", "val"):
        for k in range(30):
            scene, _, cats = catalog_scene(split, 0, k)
            cat_meshes.append(scene.mesh)
        cat_meshes.append(catalog_scene(split, 0, 0, context=0.0, homes=1.0)[0].mesh)  # a catalog home
    houses = [load_house(f"train-{k:04d}") for k in range(4)] + [load_house("val-0000"), load_house("test-0000")]
    cat_seeds = np.concatenate([_textured_seeds(m.attrs) for m in cat_meshes])
    house_seeds = np.concatenate([_textured_seeds(h.scene.mesh.attrs) for h in houses])
    assert cat_seeds.min() >= CATALOG_SEED_RANGE[0] and cat_seeds.max() <= CATALOG_SEED_RANGE[1]
    assert house_seeds.min() >= HOUSE_SEED_RANGE[0] and house_seeds.max() <= HOUSE_SEED_RANGE[1]
    assert HOUSE_SEED_RANGE[1] <= CATALOG_SEED_RANGE[0]
    # and no object's materials (colours + texture parameters) are shared between the two worlds
    house_mats = {row.tobytes() for h in houses for i in h.instances for row in np.unique(i.mesh.attrs, axis=0)}
    cat_mats = {row.tobytes() for m in cat_meshes for row in np.unique(m.attrs[m.ids > 0], axis=0)}
    shared = [np.frombuffer(b, np.float32) for b in house_mats & cat_mats]
    assert all(s[SEED_COLUMN] == 0 for s in shared)  # at most untextured fixed trims (e.g. black kick plates)


def test_house_frames_for_evaluation():
    frames = list(house_frames("val-0003", 4, seed=1, width=64, height=48, min_targets=1))
    assert len(frames) == 4
    for f in frames:
        assert f.scene_id == "val-0003" and f.rgb.shape == (48, 64, 3)
        assert f.categories and all(1 <= c <= 6 for c in f.categories.values())
        assert set(f.categories) <= set(np.unique(f.instance_ids).tolist())
        assert f.pose_matrix.shape == (4, 4)
