"""TerrainNet: config, shapes, ranges, TorchScript, batch independence."""

from __future__ import annotations

import pytest
import torch
from tiny_configs import tiny_grid, tiny_v1

from terrain.model.config import ModelConfig
from terrain.model.network import TerrainNet, count_parameters
from terrain.train.export import probe_input, torchscript_warnings_silenced

SMALL = tiny_v1(patch_size=4)
GRID = tiny_grid(n_queries=12)


def test_config_roundtrip_and_validation() -> None:
    cfg = ModelConfig()
    again = ModelConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.n_predicted == cfg.n_queries * cfg.patch_size
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"depth": 3})
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(dim=30, heads=4, group_dims=(8, 8, 8, 30))
    with pytest.raises(ValueError, match="n_points >= n_mid"):
        ModelConfig(n_mid=8192)


def test_a_config_saved_before_v2_still_means_the_v1_model() -> None:
    """v1 checkpoints and manifests lack the keys added with v2: they must rebuild the v1 shape,
    not today's defaults (which describe v2)."""
    from terrain.model.config import PRE_V2_VALUES, V1_OVERRIDES

    v1_saved = {k: v for k, v in ModelConfig.from_dict(V1_OVERRIDES).to_dict().items() if k not in PRE_V2_VALUES}
    assert ModelConfig.from_dict(v1_saved) == ModelConfig.from_dict(V1_OVERRIDES)
    assert ModelConfig.from_dict(v1_saved).patch_layout == "fold" and ModelConfig().patch_layout == "grid"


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
            enc, net.pos_embed(p_xyz), p_xyz, (x - net.norm_center) / net.norm_scale, x[..., 3:]
        )
    best = torch.topk(logits, SMALL.n_queries, dim=1)[1]
    assert torch.equal(centres, net.queries.anchors[best])
    assert torch.equal(q_logit, torch.gather(logits, 1, best))


@pytest.mark.parametrize("cfg", [SMALL, GRID, ModelConfig()], ids=["v1-shape", "grid", "v2-default"])
def test_every_parameter_gets_a_gradient(cfg: ModelConfig) -> None:
    """A parameter outside the graph makes DistributedDataParallel fail (the torchrun path)."""
    net = TerrainNet(cfg).train()
    pred, conf, logits = net.forward_train(probe_input(cfg.n_points, batch=2))
    (pred.mean() + conf.mean() + logits.mean()).backward()
    assert [n for n, p in net.named_parameters() if p.grad is None] == []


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
        x = probe_input(net.n_points, batch=b, seed=b)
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


def test_grid_layout_gives_every_point_its_own_sub_cell() -> None:
    """With a zero head, the grid layout puts a query's 2 x 2 points on its anchor cell's sub-cell
    centres at the anchor height; a trained head moves them by at most patch_scale_m in x/y."""
    net = TerrainNet(GRID).eval()
    x = probe_input(GRID.n_points, batch=2)
    with torch.no_grad():
        moved, _ = net(x)
        for p in net.fold_out.parameters():
            torch.nn.init.zeros_(p)
        pred, _ = net(x)
        anchors_n = net.queries(*_encode(net, x))[0]  # the selected anchor centres, normalised
    centres = anchors_n * net.norm_scale + net.norm_center
    cell_m = 51.2 / GRID.anchor_grid
    patches = pred.reshape(2, GRID.n_queries, 4, 3)
    offsets = patches - centres.unsqueeze(2)  # (B, Q, 4, 3)
    quarter = cell_m / 4
    assert torch.allclose(offsets[..., :2].abs(), torch.full_like(offsets[..., :2], quarter), atol=1e-4)
    assert len({tuple(o) for o in offsets[0, 0, :, :2].round(decimals=3).tolist()}) == 4  # four distinct sub-cells
    assert torch.allclose(pred[..., 2], torch.full_like(pred[..., 2], GRID.anchor_z_m), atol=1e-4)
    shift = (moved - pred).reshape(2, GRID.n_queries, 4, 3)
    assert (shift[..., :2].abs() <= GRID.patch_scale_m + 1e-4).all()
    assert (shift[..., 2].abs() <= GRID.z_range_m + 1e-4).all()


def _encode(
    net: TerrainNet, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    xyz = (x[..., :3] - net.norm_center) / net.norm_scale
    p_xyz, p_feat = net.grouper(xyz)
    p_pos = net.pos_embed(p_xyz)
    h = net.input_proj(p_feat)
    for blk in net.encoder:
        h = blk(h, p_pos, p_xyz)
    return net.enc_norm(h), p_pos, p_xyz, xyz, x[..., 3:]


def test_grid_layout_config_is_validated() -> None:
    with pytest.raises(ValueError, match="patch_layout must be"):
        ModelConfig(patch_layout="spiral")
    with pytest.raises(ValueError, match="square patch_size"):
        ModelConfig(patch_layout="grid", patch_size=6)
    with pytest.raises(ValueError, match="query_mode='anchors'"):
        ModelConfig(patch_layout="grid", patch_size=4, query_mode="global")
    with pytest.raises(ValueError, match="bev_stride must be 1 or 2"):
        ModelConfig(bev_stride=3)
    with pytest.raises(ValueError, match="divisible by 2\\^bev_unet_levels"):
        ModelConfig(anchor_grid=32, bev_unet_levels=6)


@pytest.mark.parametrize("bev", [{}, {"bev_dilations": [1], "bev_unet_levels": 2}])
def test_grid_model_scripts_and_matches_eager(bev: dict) -> None:
    torch.manual_seed(1)
    net = TerrainNet(ModelConfig.from_dict({**GRID.to_dict(), **bev})).eval()
    with torchscript_warnings_silenced():
        scripted = torch.jit.script(net)
    x = probe_input(GRID.n_points, batch=2, seed=4)
    with torch.no_grad():
        e, s = net(x), scripted(x)
    assert torch.allclose(e[0], s[0], atol=1e-4) and torch.allclose(e[1], s[1], atol=1e-5)


def test_free_space_counts_the_rays_that_pass_over_each_cell() -> None:
    """FreeSpace: a cell nearer the sensor than a return in the same azimuth bin has that ray over it;
    the return's own range bin, the cells behind it and the cells on other bearings have none."""
    from terrain.model.queries import FreeSpace

    cfg = ModelConfig()
    scale, centre = cfg.norm_scale_m, torch.tensor(cfg.norm_center_m)
    # 0.8 m cells; 255 azimuth bins put the 45-degree bearing inside a bin (256 put it on an edge)
    fs = FreeSpace(
        64, 0.8 / scale, -centre[0].item() / scale, -25.6 / scale, (-centre[0].item() / scale, 0.0), n_az=255
    )
    # cells (i, 32 + i) have their centres (0.8 i + 0.4) * (1, 1) on the 45-degree bearing
    returns = torch.tensor([[[10.0, 10.0, -1.7], [20.0, 20.0, 0.5]]])  # ranges 14.1 m and 28.3 m
    out = torch.expm1(fs((returns - centre) / scale))[0, 0].round()  # (64, 64) ray counts
    diagonal = torch.stack([out[i, 32 + i] for i in range(32)])
    # range bins floor(sqrt(2) (i + 0.5)): below 17 (the 10 m return's) for i <= 11, below 35 for i <= 24
    assert diagonal.tolist() == [2.0] * 12 + [1.0] * 13 + [0.0] * 7
    assert out.sum() == diagonal.sum()  # every other cell is on another bearing: never seen
    assert fs(torch.zeros(2, 5, 3)).shape == (2, 1, 64, 64)


def test_the_free_space_and_ground_inputs_script_and_keep_batch_independence() -> None:
    cfg = tiny_grid(n_queries=12, bev_free_space=True, bev_ground_relative=True)
    torch.manual_seed(0)
    model = TerrainNet(cfg).eval()
    x = probe_input(cfg.n_points, batch=2)
    with torch.no_grad(), torchscript_warnings_silenced():
        scripted = torch.jit.script(model)
        pred, conf = model(x)
        pred_s, conf_s = scripted(x)
        pred_1, _ = model(x[1:])
    assert torch.allclose(pred, pred_s, atol=1e-5) and torch.allclose(conf, conf_s, atol=1e-6)
    assert torch.allclose(pred[1:], pred_1, atol=1e-5)


def test_height_above_ground_is_measured_from_the_lowest_return_nearby() -> None:
    """bev_ground_relative: a point's input height is metres above the lowest point within one cell
    around it, so the same curb reads the same on a 2 m slope; cells two apart do not mix."""
    from terrain.model.queries import BevEncoder

    cfg = ModelConfig()
    bev = BevEncoder(64, 8, cfg.norm_center_m, cfg.norm_scale_m, stride=1, ground_relative=True)
    centre = torch.tensor(cfg.norm_center_m)
    # a road at z = -1.7 with a 0.15 m curb beside it (next cell), and the same 2 m higher, 8 m away
    pts_m = torch.tensor([[[10.1, 0.1, -1.7], [10.9, 0.1, -1.55], [18.1, 0.1, 0.3], [18.9, 0.1, 0.45]]])
    xyz = (pts_m - centre) / cfg.norm_scale_m
    f = bev.fine
    i = torch.floor((xyz[..., 0] - bev.x0_n) / bev.cell_n).long()
    j = torch.floor((xyz[..., 1] - bev.y0_n) / bev.cell_n).long()
    h = bev.height_above_ground(xyz[..., 2], i * f + j)[0, :, 0]
    assert torch.allclose(h, torch.tensor([0.0, 0.15, 0.0, 0.15]), atol=1e-5)
