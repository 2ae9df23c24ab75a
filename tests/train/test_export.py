"""Export: numeric versions, a manifest the service accepts, sha256, TorchScript == eager."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tiny_configs import tiny_v1

from terrain.model.config import ModelConfig
from terrain.model.loss import LossConfig
from terrain.model.network import TerrainNet
from terrain.train.cli import main as cli_main
from terrain.train.export import ExportError, export_model, load_torchscript, probe_input
from terrain.train.train import RunState, TrainConfig, save_checkpoint  # noqa: I001
from terrain_spec.manifest import ManifestError, ModelManifest

SMALL = tiny_v1(patch_size=4)


def test_export_writes_a_valid_version_whose_torchscript_equals_eager(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = TerrainNet(SMALL).eval()
    vdir = export_model(
        net, tmp_path, "m", confidence_threshold=0.4, metrics={"acc": 0.9}, training={"steps": 0}, description="test"
    )
    assert vdir == tmp_path / "m" / "1"
    man = ModelManifest.read(vdir)  # the service's reader validates the schema
    man.verify_file(vdir)  # sha256 of model.pt matches
    assert man.n_points == 256 and man.n_predicted == SMALL.n_predicted
    assert man.confidence_threshold == 0.4 and man.metrics == {"acc": 0.9}
    assert man.torch_version == torch.__version__ and man.created_utc.endswith("Z")
    assert ModelConfig.from_dict({k: v for k, v in man.model_config.items() if k != "n_parameters"}) == SMALL
    scripted = load_torchscript(vdir / man.model_file)
    x = probe_input(256, batch=3, seed=7)
    with torch.no_grad():
        (pe, ce), (ps, cs) = net(x), scripted(x)
    assert torch.allclose(pe, ps, atol=1e-4) and torch.allclose(ce, cs, atol=1e-5)


def test_versions_increment_and_existing_ones_are_only_replaced_on_request(tmp_path: Path) -> None:
    net = TerrainNet(SMALL)
    assert export_model(net, tmp_path, "m").name == "1"
    assert export_model(net, tmp_path, "m").name == "2"
    with pytest.raises(ExportError, match="already exists"):
        export_model(net, tmp_path, "m", version=1)
    sha_before = ModelManifest.read(tmp_path / "m" / "1").sha256
    torch.manual_seed(1)
    export_model(TerrainNet(SMALL), tmp_path, "m", version=1, overwrite=True, description="replaced")
    man = ModelManifest.read(tmp_path / "m" / "1")
    assert man.description == "replaced" and man.sha256 != sha_before
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["1", "2"]  # no temp folders left


def test_tampered_model_file_fails_the_sha256_check(tmp_path: Path) -> None:
    vdir = export_model(TerrainNet(SMALL), tmp_path, "m")
    with open(vdir / "model.pt", "ab") as f:
        f.write(b"x")
    with pytest.raises(ManifestError, match="sha256"):
        ModelManifest.read(vdir).verify_file(vdir)


def test_cli_export_from_a_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    net = TerrainNet(SMALL)
    opt = torch.optim.AdamW(net.parameters())
    state = RunState(step=3, best_step=3, history=[{"kind": "val", "step": 3, "best_threshold": 0.6, "score": 1.0}])
    ckpt = tmp_path / "ckpt.pt"
    save_checkpoint(ckpt, net, opt, state, SMALL, LossConfig(), TrainConfig())
    assert cli_main(["export", "--checkpoint", str(ckpt), "--store", str(tmp_path / "store"), "--name", "m"]) == 0
    vdir = Path(capsys.readouterr().out.strip())
    man = json.loads((vdir / "manifest.json").read_text())
    assert man["confidence_threshold"] == 0.6  # the validation's choice
    assert man["training"]["steps"] == 3 and man["metrics"]["periodic_validation"]["step"] == 3
    assert man["preprocess"]["voxel_m"] == 0.0
    # a preprocessing override goes into the manifest the service preprocesses with
    argv = ["export", "--checkpoint", str(ckpt), "--store", str(tmp_path / "store"), "--name", "m"]
    assert cli_main([*argv, "--preprocess", "voxel_m=0.1"]) == 0
    man = json.loads((Path(capsys.readouterr().out.strip()) / "manifest.json").read_text())
    assert man["preprocess"]["voxel_m"] == 0.1 and man["preprocess"]["n_points"] == SMALL.n_points
    with pytest.raises(SystemExit, match="bad override 'voxel=0.1' for PreprocessSpec"):
        cli_main([*argv, "--preprocess", "voxel=0.1"])


def test_export_refuses_a_preprocessing_that_disagrees_with_the_networks_input_columns(tmp_path: Path) -> None:
    from terrain_spec.preprocess import PreprocessSpec

    net = TerrainNet(tiny_v1(bev_intensity=True)).eval()
    with pytest.raises(ExportError, match=r"preprocess intensity=False but the model's bev_intensity=True"):
        export_model(net, tmp_path / "store", preprocess=PreprocessSpec(n_points=net.n_points))
    vdir = export_model(net, tmp_path / "store", preprocess=PreprocessSpec(n_points=net.n_points, intensity=True))
    m = ModelManifest.read(vdir)
    assert m.inputs[0].shape == (-1, net.n_points, 4) and m.preprocess.intensity
    x = probe_input(net.n_points, intensity=True)
    with torch.no_grad():
        for a, b in zip(net(x), load_torchscript(vdir / m.model_file)(x), strict=True):
            assert torch.allclose(a, b, atol=1e-5)
