"""Test-time mirroring (terrain/model/mirror.py): the support rule on hand-made points, the two views of a
network, TorchScript, and the export and store round trip of a mirrored version."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tiny_configs import tiny_grid

from terrain.model.mirror import MirrorAgreement, mirror_support
from terrain.model.network import TerrainNet
from terrain.train.cli import main as cli_main
from terrain.train.export import export_model, load_torchscript, network_from_store, probe_input, script_model
from terrain.train.train import initial_weights
from terrain_spec.manifest import ModelManifest


def _pts(*xy: tuple[float, float]) -> torch.Tensor:
    return torch.tensor([[[x, y, -1.7] for x, y in xy]], dtype=torch.float32)


def test_support_is_the_best_other_view_confidence_within_the_pixel_square() -> None:
    # pixel (i, j) covers x in [0.2 i, 0.2 i + 0.2), y in [-25.6 + 0.2 j, ...): (10.1, 0.1) is pixel (50, 128)
    points = _pts((10.1, 0.1), (20.1, 0.1), (30.1, 0.1), (60.0, 0.0), (10.1, -30.0))
    other = _pts((10.5, 0.5), (10.3, 0.1), (20.7, 0.1), (30.1, 0.1))
    other_conf = torch.tensor([[0.3, 0.8, 0.9, 0.0]])
    s = mirror_support(points, other, other_conf, support_px=2)
    # (10.1, 0.1): two neighbours 1 and 2 px away, the best counts; (20.1, 0.1): 3 px away, not within 2;
    # (30.1, 0.1): on the same pixel, confidence 0; off the grid in x and in y: 0
    assert s[0].tolist() == pytest.approx([0.8, 0.0, 0.0, 0.0, 0.0])
    assert mirror_support(points, other, other_conf, support_px=3)[0, 1] == pytest.approx(0.9)
    assert mirror_support(points, other, other_conf, support_px=0)[0, 0] == 0.0  # own pixel only
    # an other-view point off the grid supports nothing, even beside a point on its edge
    assert mirror_support(_pts((0.05, 0.0)), _pts((-0.1, 0.0)), torch.tensor([[1.0]]), 2).item() == 0.0


@pytest.fixture(scope="module")
def net() -> TerrainNet:
    torch.manual_seed(0)
    return TerrainNet(tiny_grid()).eval()


def test_the_two_views_their_confidences_and_torchscript(net: TerrainNet) -> None:
    wrapped = MirrorAgreement(net, 2).eval()
    x = probe_input(net.n_points, batch=2)
    mirrored = x.clone()
    mirrored[..., 1] = -mirrored[..., 1]
    m = net.cfg.n_predicted
    with torch.no_grad():
        own_xyz, own_conf = net(x)
        mir_xyz, mir_conf = net(mirrored)
        xyz, conf = wrapped(x)
        scripted = script_model(wrapped)(x)  # the export's compiler, which checks it against eager too
        swapped_xyz, swapped_conf = wrapped(mirrored)
    assert xyz.shape == (2, 2 * m, 3) and conf.shape == (2, 2 * m)
    assert torch.equal(xyz[:, :m], own_xyz)  # the input's own view first, as the network answers it
    back = mir_xyz.clone()
    back[..., 1] = -back[..., 1]
    assert torch.allclose(xyz[:, m:], back)  # then the mirror view, mirrored back
    expect = 0.5 * (own_conf + mirror_support(own_xyz, back, mir_conf, 2))
    assert torch.allclose(conf[:, :m], expect)
    assert bool((conf >= 0).all() and (conf <= 1).all())
    for a, b in zip((xyz, conf), scripted, strict=True):
        assert torch.allclose(a, b, atol=1e-5)
    # a mirrored scan swaps the views: its own view is ours mirrored, with the same confidences
    assert torch.allclose(swapped_xyz[:, :m, 1], -xyz[:, m:, 1]) and torch.allclose(swapped_conf[:, :m], conf[:, m:])
    with pytest.raises(ValueError, match="support_px must be >= 0"):
        MirrorAgreement(net, -1)


def test_a_mirrored_export_answers_both_views_and_its_network_comes_back_bit_for_bit(
    net: TerrainNet, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plain = export_model(net, tmp_path, "m", confidence_threshold=0.2)
    assert cli_main(["export", "--network-from", str(plain), "--store", str(tmp_path), "--name", "m",
                     "--confidence-threshold", "0.3", "--mirror-support-px", "2"]) == 0
    vdir = Path(capsys.readouterr().out.strip())
    man = ModelManifest.read(vdir)
    assert man.version == 2 and man.confidence_threshold == 0.3
    assert man.n_predicted == 2 * net.cfg.n_predicted and man.model_config["mirror_support_px"] == 2
    assert man.training["network_from"] == "m/1" and man.training["network_sha256"] == ModelManifest.read(plain).sha256
    x = probe_input(net.n_points, batch=1, seed=3)
    with torch.no_grad():
        want = MirrorAgreement(net, 2).eval()(x)
        got = load_torchscript(vdir / man.model_file)(x)
    for a, b in zip(want, got, strict=True):
        assert torch.allclose(a, b, atol=1e-5)
    # the network inside, for a fine-tune or another export: the same weights
    inner, source = network_from_store(vdir)
    assert source.version == 2
    for (k, a), (k2, b) in zip(net.state_dict().items(), inner.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(a, b)
    cfg, weights = initial_weights(vdir)
    assert cfg == net.cfg and set(weights) == set(net.state_dict())


def test_export_from_the_store_needs_a_threshold_and_one_source(net: TerrainNet, tmp_path: Path) -> None:
    plain = export_model(net, tmp_path, "m")
    with pytest.raises(SystemExit, match="needs --confidence-threshold"):
        cli_main(["export", "--network-from", str(plain), "--store", str(tmp_path), "--name", "m"])
    with pytest.raises(SystemExit):  # argparse: --checkpoint and --network-from exclude each other
        cli_main(["export", "--network-from", str(plain), "--checkpoint", "x.pt", "--store", str(tmp_path)])
