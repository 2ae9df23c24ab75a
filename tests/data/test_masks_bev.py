import numpy as np
import pytest

from terrain.data import bev
from terrain.data.masks import MorphologySegmenter, SamSegmenter, make_segmenter


def test_bev_pixels_follow_the_voxel_grid():
    pts = np.array([[0.0, -25.6, 0], [0.19, -25.41, 0], [0.2, -25.4, 0], [51.1, 25.5, 0], [51.2, 0, 0], [-0.01, 0, 0]])
    i, j, inside = bev.bev_pixels(pts)
    assert i[:4].tolist() == [0, 0, 1, 255] and j[:4].tolist() == [0, 0, 1, 255]
    assert inside.tolist() == [True, True, True, True, False, False]
    assert np.allclose(bev.pixel_centers(np.array([0]), np.array([0])), [[0.1, -25.5]])


def test_in_mask_reads_the_pixel_of_each_point():
    mask = np.zeros(bev.BEV_SHAPE, dtype=np.int32)
    mask[10, 20] = 3
    pts = np.array([[2.05, -25.6 + 4.05, 0.0], [2.25, -25.6 + 4.05, 0.0], [60.0, 0.0, 0.0]])
    assert bev.in_mask(pts, mask).tolist() == [True, False, False]
    assert bev.mask_ids(pts, mask).tolist() == [3, 0, 0]
    with pytest.raises(ValueError, match=r"shape \(256, 256\)"):
        bev.in_mask(pts, np.zeros((10, 10)))


def test_morphology_joins_near_pixels_and_separates_far_blobs():
    img = np.zeros(bev.BEV_SHAPE, dtype=bool)
    img[50:60, 50:60] = True
    img[50:60, 63:70] = True  # 3 px gap: closed by radius 3
    img[200:210, 200:210] = True  # far away: its own cluster
    img[0:4, 0:255] = True  # touching the border: must survive the closing
    seg = MorphologySegmenter(closing_radius_px=3).segment(img)
    assert seg.dtype == np.int32 and seg.shape == img.shape
    assert (seg[img] > 0).all()  # every input pixel is in some mask
    assert seg[55, 55] == seg[55, 65] != seg[205, 205]
    assert len(np.unique(seg[img])) == 3


def test_zero_radius_is_plain_connected_components():
    img = np.zeros((20, 20), dtype=bool)
    img[2, 2] = img[2, 4] = True
    seg = MorphologySegmenter(0).segment(img)
    assert seg[2, 2] != seg[2, 4] and seg.max() == 2


def test_segmenter_factory_and_sam_never_downloads(tmp_path):
    assert isinstance(make_segmenter("morphology", closing_radius_px=1), MorphologySegmenter)
    with pytest.raises(ValueError, match="unknown segmenter 'dbscan'"):
        make_segmenter("dbscan")
    with pytest.raises(FileNotFoundError, match="weights must be on disk"):
        SamSegmenter(tmp_path / "sam_vit_b.pth")


def test_sam_backend_glue_with_a_stand_in_model(tmp_path, monkeypatch):
    """The SAM path with a stand-in `segment_anything` (the real one needs weights we do not ship):
    SAM's masks become clusters, and Y pixels SAM leaves out still land in a fallback cluster."""
    import sys
    import types

    calls = {}

    class FakeSam:
        def to(self, device):
            calls["device"] = device
            return self

    class FakeGenerator:
        def __init__(self, model):
            calls["model"] = model

        def generate(self, image):
            assert image.shape == (256, 256, 3) and image.dtype == np.uint8
            seg = np.zeros((256, 256), dtype=bool)
            seg[0:50, 0:50] = True  # covers the first blob only
            return [{"segmentation": seg, "area": int(seg.sum())}]

    def build_vit_b(checkpoint):
        calls["ckpt"] = checkpoint
        return FakeSam()

    fake = types.ModuleType("segment_anything")
    fake.sam_model_registry = {"vit_b": build_vit_b}
    fake.SamAutomaticMaskGenerator = FakeGenerator
    monkeypatch.setitem(sys.modules, "segment_anything", fake)
    ckpt = tmp_path / "sam_vit_b.pth"
    ckpt.write_bytes(b"weights")
    seg = make_segmenter("sam", checkpoint=str(ckpt))
    assert calls["ckpt"] == str(ckpt) and calls["device"] == "cpu"
    occ = np.zeros((256, 256), dtype=bool)
    occ[10:20, 10:20] = True  # inside SAM's mask
    occ[100:110, 100:110] = True  # SAM missed it
    out = seg.segment(occ)
    assert (out[occ] > 0).all() and (out[~occ] == 0).all()
    assert out[15, 15] == 1 and out[105, 105] == 2
