"""Tests of the distillation networks: Chamfer distance, PointNet encoder, autoencoder pre-training, students."""

from __future__ import annotations

import os

import pytest
import torch

from dexsingrasp_ms.cloud_encoder import PointCloudAutoencoder, PointNetEncoder, chamfer_distance, load_encoder
from dexsingrasp_ms.distill.pretrain import PretrainConfig, pretrain_autoencoder
from dexsingrasp_ms.policies.student_networks import (
    STUDENT_DIM,
    STUDENT_GROUPS,
    StudentMLP,
    StudentTransformer,
    build_student,
)


def _box_clouds(m: int, n: int, seed: int = 0, scale: float = 1.0) -> torch.Tensor:
    """``m`` clouds of ``n`` points on the surfaces of random boxes (half sizes 2-7 cm times ``scale``)."""
    g = torch.Generator().manual_seed(seed)
    half = (0.02 + 0.05 * torch.rand(m, 1, 3, generator=g)) * scale
    u = torch.rand(m, n, 3, generator=g) * 2 - 1
    face_axis = torch.randint(0, 3, (m, n), generator=g)
    sign = torch.randint(0, 2, (m, n), generator=g).float() * 2 - 1
    u.scatter_(2, face_axis.unsqueeze(-1), sign.unsqueeze(-1))
    centre = torch.rand(m, 1, 3, generator=g) * 0.2
    return u * half + centre * scale


# ---------------------------------------------------------------- Chamfer


def test_chamfer_hand_computed():
    a = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    b = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 0.0]]])
    # a -> b: 0 (to b0), 1 (to b0 or b2)   -> mean 0.5
    # b -> a: 0, 4 (b1 to a0), 1 (b2 to a1) -> mean 5/3
    assert chamfer_distance(a, b).item() == pytest.approx(0.5 + 5 / 3, abs=1e-6)
    # Euclidean: a -> b mean (0 + 1) / 2, b -> a mean (0 + 2 + 1) / 3
    assert chamfer_distance(a, b, squared=False).item() == pytest.approx(0.5 + 1.0, abs=1e-6)
    assert torch.allclose(chamfer_distance(a, b), chamfer_distance(b, a))


def test_chamfer_zero_symmetric_batched():
    x, y = torch.randn(4, 50, 3), torch.randn(4, 30, 3)
    assert chamfer_distance(x, x).shape == (4,)
    assert torch.allclose(chamfer_distance(x, x), torch.zeros(4), atol=1e-5)
    assert torch.allclose(chamfer_distance(x, y), chamfer_distance(y, x), atol=1e-6)
    brute = ((x[:, :, None] - y[:, None]) ** 2).sum(-1)
    ref = brute.min(2).values.mean(1) + brute.min(1).values.mean(1)
    assert torch.allclose(chamfer_distance(x, y), ref, atol=1e-5)


# ---------------------------------------------------------------- encoder


def test_encoder_shape_and_permutation_invariance():
    enc = PointNetEncoder()
    x = torch.randn(3, 128, 3)
    f = enc(x)
    assert f.shape == (3, 128)
    perm = torch.randperm(128)
    assert torch.allclose(enc(x[:, perm]), f, atol=1e-5)
    assert enc(x.reshape(1, 3, 128, 3)).shape == (1, 3, 128)
    assert enc.config == dict(feature_dim=128, point_dims=(64, 128, 256), head_dims=(256,))


def test_encoder_uses_centred_shape_and_mean():
    enc = PointNetEncoder()
    x = torch.randn(1, 64, 3)
    c = x - x.mean(1, keepdim=True)
    # the same centred shape around the same mean (built two ways) gives the same feature
    assert torch.allclose(enc(c + x.mean(1, keepdim=True)), enc(x), atol=1e-5)
    # a translated cloud differs only through the mean channel, but it does differ
    assert not torch.allclose(enc(x + torch.tensor([0.5, 0.0, 0.0])), enc(x), atol=1e-4)


def test_autoencoder_shapes():
    ae = PointCloudAutoencoder(num_points=64)
    x = torch.randn(2, 64, 3) + 5.0
    recon = ae(x)
    assert recon.shape == (2, 64, 3)
    # offsets are added to the input mean: a fresh decoder's output is centred near the cloud's centroid
    assert (recon.mean(1) - x.mean(1)).abs().max() < 1.0
    assert ae.loss(x).dim() == 0


# ---------------------------------------------------------------- pre-training


def _cfg(epochs: int) -> PretrainConfig:
    return PretrainConfig(epochs=epochs, batch_size=8, lr=1e-3, seed=0, val_fraction=0.25)


def test_pretrain_lowers_loss_and_loads_frozen_encoder(tmp_path):
    # decimetre boxes: with 64 points on 5 cm boxes the sampling floor of the Chamfer is close to the untrained loss
    clouds = _box_clouds(32, 64, scale=5.0)
    torch.manual_seed(0)  # pretrain_autoencoder seeds its init the same way
    untrained = PointCloudAutoencoder(num_points=64).loss(clouds).item()
    path = tmp_path / "ae.pt"
    out = pretrain_autoencoder(clouds, str(path), _cfg(10), progress=False, log=lambda *a: None)
    ckpt = torch.load(path, weights_only=True)
    hist = ckpt["history"]
    assert len(hist) == 10 and out["epochs_run"] == 10 and ckpt["epoch"] == 10
    assert out["train_chamfer"] == hist[-1]["train_chamfer"] < 0.5 * untrained
    assert out["val_chamfer"] is not None and out["val_chamfer"] < 0.5 * untrained
    assert ckpt["kind"] == "pointnet_autoencoder" and ckpt["format_version"] == 1 and ckpt["num_points"] == 64
    assert (path.stat().st_mode & 0o777) == 0o644

    enc = load_encoder(path)
    assert isinstance(enc, PointNetEncoder) and not enc.training
    assert all(not p.requires_grad for p in enc.parameters())
    assert enc(clouds[:2]).shape == (2, 128)

    # any checkpoint dict with "encoder" + "encoder_config" (e.g. a student checkpoint)
    student_ckpt = tmp_path / "student.pt"
    torch.save({"encoder": ckpt["encoder"], "encoder_config": ckpt["encoder_config"], "model": {}}, student_ckpt)
    assert torch.allclose(load_encoder(student_ckpt)(clouds[:2]), enc(clouds[:2]))


def test_pretrain_resume_equivalence(tmp_path):
    clouds = _box_clouds(16, 64, seed=1)
    quiet = dict(progress=False, log=lambda *a: None)
    straight, split = tmp_path / "straight.pt", tmp_path / "split.pt"
    pretrain_autoencoder(clouds, straight, _cfg(4), **quiet)
    pretrain_autoencoder(clouds, split, _cfg(2), **quiet)
    out = pretrain_autoencoder(clouds, split, _cfg(4), resume=True, **quiet)
    assert out["epochs_run"] == 2 and out["epoch"] == 4
    a, b = torch.load(straight, weights_only=True), torch.load(split, weights_only=True)
    assert a["epoch"] == b["epoch"] == 4
    for part in ("encoder", "decoder"):
        for k in a[part]:
            assert torch.allclose(a[part][k], b[part][k], atol=1e-6), (part, k)
    assert [h["train_chamfer"] for h in a["history"]] == pytest.approx([h["train_chamfer"] for h in b["history"]])


def test_load_encoder_errors_name_the_path(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_encoder(missing)

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(ValueError, match="garbage.pt"):
        load_encoder(garbage)

    good = tmp_path / "good.pt"
    enc = PointNetEncoder()
    torch.save({"encoder": enc.state_dict(), "encoder_config": enc.config}, good)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated.pt"):
        load_encoder(truncated)

    not_dict = tmp_path / "list.pt"
    torch.save([1, 2, 3], not_dict)
    with pytest.raises(ValueError, match="list.pt"):
        load_encoder(not_dict)

    no_keys = tmp_path / "nokeys.pt"
    torch.save({"model": {}}, no_keys)
    with pytest.raises(ValueError, match="nokeys.pt"):
        load_encoder(no_keys)

    wrong_shape = tmp_path / "shape.pt"
    torch.save({"encoder": enc.state_dict(), "encoder_config": dict(enc.config, feature_dim=64)}, wrong_shape)
    with pytest.raises(ValueError, match="shape.pt"):
        load_encoder(wrong_shape)


# ---------------------------------------------------------------- students


def test_student_groups_tile():
    assert list(STUDENT_GROUPS) == ["robot", "prev_action", "cloud_centroid", "hand_cloud_dist", "time", "visual"]
    covered = []
    for s in STUDENT_GROUPS.values():
        covered.extend(range(s.start, s.stop))
    assert covered == list(range(STUDENT_DIM)) and STUDENT_DIM == 275
    assert STUDENT_GROUPS["visual"] == slice(147, 275)


@pytest.mark.parametrize("kind", ["mlp", "transformer"])
def test_student_shapes_normalizer_and_config(kind):
    net = build_student(kind)
    assert net(torch.randn(5, 275)).shape == (5, 22)
    assert net(torch.randn(2, 3, 275)).shape == (2, 3, 22)
    assert net(torch.randn(275)).shape == (22,)

    x = torch.randn(4, 275)
    mean, std = torch.randn(275), torch.rand(275) + 0.5
    ref = net(x)
    net.set_normalizer(mean, std)
    assert torch.allclose(net(x * std + mean), ref, atol=1e-4)
    assert torch.equal(net.state_dict()["obs_mean"], mean)

    rebuilt = build_student(kind, **net.config)
    rebuilt.load_state_dict(net.state_dict())
    assert torch.allclose(rebuilt(x), net(x))


def test_build_student_unknown():
    with pytest.raises(ValueError, match="nope"):
        build_student("nope")


@pytest.mark.parametrize("cls", [StudentMLP, StudentTransformer])
def test_student_fits_regression(cls):
    torch.manual_seed(0)
    kwargs = dict(hidden=(64, 64)) if cls is StudentMLP else dict(d_model=32, dim_feedforward=64, head_hidden=64)
    net = cls(**kwargs)
    x, y = torch.randn(64, 275), torch.randn(64, 22) * 0.5
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    first = None
    for _ in range(30):
        loss = torch.nn.functional.mse_loss(net(x), y)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.7 * first


class _RunsCode:
    """A pickle that would create ``marker`` when unpickled by a loader that runs code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


def test_no_checkpoint_loader_runs_code(tmp_path):
    """Checkpoints are exchanged between researchers: every loader reads them with
    ``weights_only=True``, so a crafted file is refused (ValueError naming it) and its code never runs."""
    from dexsingrasp_ms.distill.pretrain import PretrainConfig, pretrain_autoencoder
    from dexsingrasp_ms.policies.specs import PolicySpecError, make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint
    from dexsingrasp_ms.rl.labelled_rollouts import load_steps

    marker = tmp_path / "code_ran"
    enc = PointNetEncoder()
    evil = tmp_path / "evil.pt"
    torch.save(
        {
            "kind": "dexsingrasp_student",
            "encoder": enc.state_dict(),
            "encoder_config": enc.config,
            "x": _RunsCode(marker),
        },
        evil,
    )
    loaders = [
        lambda: load_encoder(evil),
        lambda: load_student_checkpoint(str(evil)),
        lambda: load_steps(str(evil)),
        lambda: pretrain_autoencoder(_box_clouds(4, 64), evil, PretrainConfig(epochs=1), progress=False),
    ]
    for load in loaders:
        with pytest.raises(ValueError, match="evil.pt"):
            load()
    for spec in (f"student:{evil}", f"ckpt:{evil}"):
        with pytest.raises(PolicySpecError, match="evil.pt"):
            make_policy(spec, 1)
    assert not marker.exists()
