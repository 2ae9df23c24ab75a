"""Point ops against slow, obviously correct references (brute force, loops, numpy FPS)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from terrain.model.ops import KNN_BLOCK, farthest_point_sample, group_points, index_points, knn, square_distance
from terrain.train.export import torchscript_warnings_silenced
from terrain_spec.preprocess import naive_fps


def assert_close(a: torch.Tensor, b: torch.Tensor, atol: float, what: str) -> None:
    diff = float((a.double() - b.double()).abs().max())
    assert diff <= atol, f"{what}: largest difference {diff:.3g} > {atol}"


@pytest.mark.parametrize(("b", "q", "r"), [(1, 1, 1), (2, 7, 13), (3, 64, 200)])
def test_square_distance_matches_brute_force(b: int, q: int, r: int) -> None:
    g = torch.Generator().manual_seed(q * r)
    a, c = torch.randn(b, q, 3, generator=g), torch.randn(b, r, 3, generator=g)
    ref = ((a.double()[:, :, None] - c.double()[:, None]) ** 2).sum(-1)
    assert_close(square_distance(a, c), ref, 1e-5, "square_distance")
    assert (square_distance(a, a).diagonal(dim1=1, dim2=2) >= 0).all()


@pytest.mark.parametrize(("q", "r", "k"), [(5, 5, 1), (16, 40, 8), (100, 300, 16)])
def test_knn_matches_brute_force(q: int, r: int, k: int) -> None:
    g = torch.Generator().manual_seed(k)
    query, ref = torch.randn(2, q, 3, generator=g), torch.randn(2, r, 3, generator=g)
    sq, idx = knn(query, ref, k)
    for bi in range(2):
        for qi in range(q):
            d = [float(((query[bi, qi] - ref[bi, j]) ** 2).sum()) for j in range(r)]
            order = sorted(range(r), key=lambda j: d[j])[:k]
            assert idx[bi, qi].tolist() == order
            assert np.allclose(sq[bi, qi].numpy(), [d[j] for j in order], atol=1e-5)


@pytest.mark.parametrize(("r", "k"), [(4096, 8), (4096, 16), (2048, 8), (256, 1)])
def test_knn_in_blocks_equals_a_full_topk(r: int, k: int) -> None:
    """Long rows take the block path (R / KNN_BLOCK >= 4k): the same distances and neighbours as one topk,
    on clustered points too (near neighbours crowd into few blocks) and with far outliers."""
    assert r % KNN_BLOCK == 0 and r // KNN_BLOCK >= 4 * k  # these cases do take the block path
    g = torch.Generator().manual_seed(r + k)
    ref = torch.randn(2, r, 3, generator=g)
    ref[0, : r // 2] *= 0.01  # a tight cluster: the nearest of its points are all in its first blocks
    ref[1, ::97] += 100.0
    query = torch.cat([ref[:, :300], torch.randn(2, 20, 3, generator=g)], dim=1)
    sq, idx = knn(query, ref, k)
    full_sq, full_idx = torch.topk(square_distance(query, ref), k, dim=-1, largest=False, sorted=True)
    assert torch.equal(sq, full_sq)
    assert torch.equal(idx, full_idx)


def test_knn_finds_itself_first_and_rejects_bad_k() -> None:
    pts = torch.randn(1, 50, 3)
    _, idx = knn(pts, pts, 4)
    assert torch.equal(idx[0, :, 0], torch.arange(50))
    with pytest.raises(ValueError, match="k must be in"):
        knn(pts, pts, 51)


def test_index_and_group_points_match_loops() -> None:
    x = torch.randn(2, 10, 4)
    idx = torch.randint(0, 10, (2, 6, 3))
    grouped = group_points(x, idx)
    flat = index_points(x, idx[:, :, 0])
    for b in range(2):
        for q in range(6):
            assert torch.equal(flat[b, q], x[b, idx[b, q, 0]])
            for k in range(3):
                assert torch.equal(grouped[b, q, k], x[b, idx[b, q, k]])


@pytest.mark.parametrize(("n", "m"), [(10, 1), (50, 10), (300, 64)])
def test_farthest_point_sample_matches_numpy_reference(n: int, m: int) -> None:
    rng = np.random.default_rng(n)
    pts = rng.normal(size=(2, n, 3)).astype(np.float32)
    idx = farthest_point_sample(torch.from_numpy(pts), m)
    for b in range(2):
        assert idx[b].tolist() == naive_fps(pts[b], m).tolist()


def test_ops_script() -> None:
    with torchscript_warnings_silenced():
        for fn in (square_distance, knn, index_points, group_points, farthest_point_sample):
            torch.jit.script(fn)
