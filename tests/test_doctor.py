"""`artistream doctor`: packages (missing ones simulated by failing their import), checkpoints through each
backend's own loader, the device, and the exit status (0: the configured path works, 1: something it
selects is broken)."""

import pytest
import torch
from torchvision_cpu import mobile_sam_imported

from streamer.cli import main
from streamer.commands import doctor

NO_TORCHVISION_OPS = RuntimeError("operator torchvision::nms does not exist")


@pytest.fixture
def failing(monkeypatch):
    """Modules whose import fails, by name -> exception; by default a torchvision whose compiled ops do
    not match torch (as on this machine) and no cotracker."""
    fails = {"torchvision": NO_TORCHVISION_OPS,
             "cotracker.predictor": ModuleNotFoundError("No module named 'cotracker'")}
    real = doctor._import

    def fake(module):
        if module in fails:
            raise fails[module]
        return real(module)

    monkeypatch.setattr(doctor, "_import", fake)
    return fails


def run(capsys, *argv):
    rc = main(["doctor", *argv])
    return rc, capsys.readouterr().out


def line(out: str, name: str) -> str:
    """The report line of a check, and its fix line if it has one."""
    lines = out.splitlines()
    for i, text in enumerate(lines):
        if text.strip().startswith(name + " "):
            nxt = lines[i + 1] if i + 1 < len(lines) and "fix:" in lines[i + 1] else ""
            return text + "\n" + nxt
    raise AssertionError(f"no line for {name!r} in:\n{out}")


def test_defaults_work_without_the_optional_packages(failing, capsys):
    failing["ray"] = ModuleNotFoundError("No module named 'ray'")
    rc, out = run(capsys)
    assert rc == 0 and out.rstrip().endswith("the configured path works")
    minor = int(torch.__version__.split(".")[1])
    sam = line(out, "MobileSAM")
    assert "missing torchvision: RuntimeError: operator torchvision::nms does not exist" in sam
    assert f"fix: pip install 'torchvision==0.{minor + 15}.*'" in sam
    cot = line(out, "CoTracker3")
    assert "missing cotracker.predictor: ModuleNotFoundError" in cot
    assert "fix: pip install 'cotracker @ git+https://github.com/facebookresearch/co-tracker'" in cot
    assert "fix: pip install 'artistream[ray]'" in line(out, "Ray")
    assert f"ok      torch {torch.__version__}" in line(out, "DeepLab hand model")
    for name in ("rosbags", "open3d", "kiss-icp"):
        assert " ok " in line(out, name)
    for key in ("hands.checkpoint", "queries.sam_checkpoint", "tracking.checkpoint"):
        assert "  -  " in line(out, key) and "not set" in line(out, key)
    dev = line(out, "models.device=auto")
    assert " ok " in dev and ("-> cpu" in dev or "-> cuda" in dev) and f"torch {torch.__version__}" in dev


def test_a_selected_backend_without_its_package_is_broken(failing, capsys):
    rc, out = run(capsys, "tracking.backend=cotracker3", "tracking.checkpoint=/w/scaled_online.pth")
    assert rc == 1
    assert "BROKEN  cotracker.predictor" in line(out, "CoTracker3")
    ck = line(out, "tracking.checkpoint")
    assert "BROKEN  /w/scaled_online.pth: not checked" in ck and "fix: pip install 'cotracker @" in ck
    assert out.rstrip().endswith("broken: CoTracker3, tracking.checkpoint")


def test_a_selected_backend_without_a_checkpoint_names_the_key(failing, capsys):
    failing["torchvision"] = ModuleNotFoundError("No module named 'torchvision'")
    rc, out = run(capsys, "queries.mask_source=mobilesam")
    assert rc == 1
    sam = line(out, "MobileSAM")
    assert "BROKEN  torchvision: ModuleNotFoundError" in sam and "fix: pip install 'artistream[mobilesam]'" in sam
    ck = line(out, "queries.sam_checkpoint")
    assert "not set, but queries.mask_source=mobilesam needs it" in ck
    assert "fix: queries.sam_checkpoint=PATH (MobileSAM's mobile_sam.pt)" in ck


def test_a_hand_checkpoint_that_is_not_the_weights_names_the_file(failing, tmp_path, capsys):
    bad = tmp_path / "hands.ckpt"
    torch.save({"foo": torch.zeros(2)}, bad)
    rc, out = run(capsys, f"hands.checkpoint={bad}")  # hands.detector=auto: deeplab, with a checkpoint
    assert rc == 1
    ck = line(out, "hands.checkpoint")
    assert "BROKEN" in ck and str(bad) in ck and "missing key" in ck
    assert "fix: hands.checkpoint=PATH" in ck


def test_a_missing_loader_module_is_reported(failing, tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "estimator.hands.deeplab", None)
    rc, out = run(capsys, "hands.detector=deeplab", f"hands.checkpoint={tmp_path / 'h.ckpt'}")
    assert rc == 1 and "the loader is missing" in line(out, "hands.checkpoint")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_device_that_does_not_exist_is_broken(failing, capsys):
    rc, out = run(capsys, "models.device=cuda")
    assert rc == 1
    dev = line(out, "models.device=cuda")
    assert "BROKEN" in dev and "torch sees no CUDA device" in dev and "fix: models.device=cpu" in dev


def test_a_cotracker_checkpoint_loads(tmp_path, capsys):
    predictor = pytest.importorskip("cotracker.predictor")
    sd = predictor.CoTrackerOnlinePredictor(checkpoint=None).model.state_dict()
    good, bad = tmp_path / "scaled_online.pth", tmp_path / "renamed.pth"
    torch.save(sd, good)
    torch.save({("x." + k): v for k, v in sd.items()}, bad)
    rc, out = run(capsys, "tracking.backend=cotracker3", f"tracking.checkpoint={good}")
    assert rc == 0 and "loads, keys and shapes match" in line(out, "tracking.checkpoint")
    rc, out = run(capsys, "tracking.backend=cotracker3", f"tracking.checkpoint={bad}")
    assert rc == 1 and str(bad) in line(out, "tracking.checkpoint")


def test_a_mobilesam_checkpoint_loads(tmp_path, capsys):
    with mobile_sam_imported() as (module, why):
        if module is None:
            pytest.skip(f"mobile_sam does not import, even with tests/torchvision_cpu.py: {why}")
        from estimator.masks_sam import build_model

        path = tmp_path / "mobile_sam.pt"
        sd = build_model().state_dict()
        torch.save(sd, path)
        rc, out = run(capsys, "queries.mask_source=mobilesam", f"queries.sam_checkpoint={path}", "models.device=cpu")
        assert rc == 0, out
        assert " ok " in line(out, "MobileSAM")
        assert f"{path}: loads, keys and shapes match" in line(out, "queries.sam_checkpoint")
        sd.pop(next(iter(sd)))
        torch.save(sd, path)
        rc, out = run(capsys, "queries.mask_source=mobilesam", f"queries.sam_checkpoint={path}")
        assert rc == 1 and "1 missing key(s)" in line(out, "queries.sam_checkpoint")
