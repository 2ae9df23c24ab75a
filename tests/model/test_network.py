"""TerrainNet: config, shapes, ranges, TorchScript, batch independence."""

from __future__ import annotations

import pytest
import torch

from terrain.model.config import ModelConfig
from terrain.model.network import TerrainNet, count_parameters
from terrain.train.export import probe_input, torchscript_warnings_silenced

SMALL = ModelConfig(
    n_points=256,
    n_mid=64,
    n_proxies=16,
    k_group=8,
    group_dims=(16, 16, 32, 32),
    dim=32,
    heads=2,
    k_geo=4,
    n_queries=8,
    patch_size=4,
    global_dim=32,
)


def test_config_roundtrip_and_validation() -> None:
    cfg = ModelConfig()
    again = ModelConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.n_predicted == cfg.n_queries * cfg.patch_size
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"depth": 3})
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(dim=30, heads=4, group_dims=(8, 8, 8, 30))
    with pytest.raises(ValueError, match="n_points >= n_mid"):
        ModelConfig(n_mid=4096)


@pytest.mark.parametrize(
    ("downsample", "query_mode"), [("prefix", "anchors"), ("fps", "anchors"), ("prefix", "global")]
)
def test_forward_shapes_and_ranges(downsample: str, query_mode: str) -> None:
    cfg = ModelConfig.from_dict({**SMALL.to_dict(), "downsample": downsample, "query_mode": query_mode})
    net = TerrainNet(cfg).eval()
    with torch.no_grad():
        pred, conf = net(probe_input(cfg.n_points, batch=3))
    assert pred.shape == (3, cfg.n_predicted, 3) and conf.shape == (3, cfg.n_predicted)
    assert pred.dtype == torch.float32 and torch.isfinite(pred).all()
    assert ((conf >= 0) & (conf <= 1)).all()
    _, _, logits = net.forward_train(probe_input(cfg.n_points, batch=3))
    assert logits.shape == ((3, cfg.anchor_grid**2) if query_mode == "anchors" else (3, 0))


def test_anchor_queries_start_on_the_best_scored_cells() -> None:
    net = TerrainNet(SMALL).eval()
    x = probe_input(SMALL.n_points, batch=1)
    with torch.no_grad():
        enc = net.enc_norm(net.input_proj(net.grouper((x - net.norm_center) / net.norm_scale)[1]))
        p_xyz, _ = net.grouper((x - net.norm_center) / net.norm_scale)
        centres, _, q_logit, logits = net.queries(
            enc, net.pos_embed(p_xyz), p_xyz, (x - net.norm_center) / net.norm_scale
        )
    best = torch.topk(logits, SMALL.n_queries, dim=1)[1]
    assert torch.equal(centres, net.queries.anchors[best])
    assert torch.equal(q_logit, torch.gather(logits, 1, best))


def test_default_model_is_small() -> None:
    net = TerrainNet(ModelConfig())
    assert count_parameters(net) < 2_000_000  # ~1M: a step must stay cheap on 2 CPU cores


def test_rejects_wrong_input_shape() -> None:
    net = TerrainNet(SMALL)
    with pytest.raises(ValueError, match=r"expected points_xyz of shape \(B, 256, 3\)"):
        net(torch.zeros(1, 255, 3))


def test_items_of_a_batch_are_independent() -> None:
    net = TerrainNet(SMALL).eval()
    x = probe_input(SMALL.n_points, batch=2)
    with torch.no_grad():
        both = net(x)
        first = net(x[:1])
    assert torch.allclose(both[0][:1], first[0], atol=1e-5)
    assert torch.allclose(both[1][:1], first[1], atol=1e-6)


def test_torchscript_matches_eager_at_several_batch_sizes() -> None:
    torch.manual_seed(0)
    net = TerrainNet(ModelConfig()).eval()
    with torchscript_warnings_silenced():
        scripted = torch.jit.script(net)
    for b in (1, 3):
        x = probe_input(2048, batch=b, seed=b)
        with torch.no_grad():
            e, s = net(x), scripted(x)
        assert torch.allclose(e[0], s[0], atol=1e-4) and torch.allclose(e[1], s[1], atol=1e-5)


def test_normalisation_is_inside_the_module() -> None:
    """Output lives in metres: with a zero head, global queries put every point at the ROI centre."""
    net = TerrainNet(ModelConfig.from_dict({**SMALL.to_dict(), "query_mode": "global"})).eval()
    for p in net.queries.coarse[-1].parameters():
        torch.nn.init.zeros_(p)
    for p in [*net.fold_out.parameters(), *net.refine.parameters()]:
        torch.nn.init.zeros_(p)
    with torch.no_grad():
        pred, conf = net(probe_input(SMALL.n_points, batch=1))
    assert torch.allclose(pred, torch.tensor(SMALL.norm_center_m).expand_as(pred), atol=1e-5)
    assert torch.allclose(conf, torch.full_like(conf, 0.5))
