"""The learned hand detector (`hands.detector=deeplab`): the network against the published checkpoint
format and torchvision, the loader's refusals, pre-processing, the mask, d_t, the CPU stride, the CLI.
All with random weights: the authors' checkpoint is not needed."""

import functools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from frontend_scene import Scene

from estimator.config import EstimatorConfig
from estimator.frame import Frame
from estimator.frontend import FrontEnd
from estimator.hands import HandModelUnavailable, hand_signal, make_hand_detector
from estimator.hands.deeplab import MEAN, STD, DeepLabHands, DeepLabV3, load_checkpoint, preprocess
from estimator.tracking import make_tracker

MANIFEST = json.loads((Path(__file__).parent / "data" / "hand_deeplabv3_resnet50.json").read_text())["keys"]


@functools.cache
def _random_state(seed: int) -> dict:
    """A random tensor of each published shape, with the `deeplab.` prefix. Scaled like a trained
    network (conv weights ~ 1/sqrt(fan-in), BN near identity, positive running_var), so that 50 layers
    of random weights neither overflow nor vanish."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape in MANIFEST.items():
        if key.endswith("num_batches_tracked"):
            state[key] = torch.tensor(0)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        elif len(shape) == 4:
            state[key] = torch.randn(shape, generator=g) / np.sqrt(np.prod(shape[1:]))
        elif key.endswith("weight"):  # BN scale
            state[key] = 1 + 0.1 * torch.randn(shape, generator=g)
        else:  # BN shift and mean, classifier bias
            state[key] = 0.1 * torch.randn(shape, generator=g)
    return state


def random_state(seed: int = 0) -> dict:
    return dict(_random_state(seed))  # made once: 40 M numbers


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A stand-in for hands_checkpoint.ckpt in the authors' (Lightning) format."""
    path = tmp_path_factory.mktemp("deeplab") / "hands_checkpoint.ckpt"
    torch.save({"state_dict": random_state(), "epoch": 3, "global_step": 1200}, path)
    return path


@pytest.fixture(scope="module")
def net(ckpt):
    model = DeepLabV3()
    load_checkpoint(model, str(ckpt))
    return model.eval()


class Stub(torch.nn.Module):
    """Stands in for the network: fixed logits (class 1 minus class 0 = `margin`, at the model's
    input size); counts its calls and keeps its last input."""

    def __init__(self, margin: np.ndarray):
        super().__init__()
        self.margin = torch.from_numpy(margin.astype(np.float32))
        self.calls, self.last = 0, None

    def forward(self, x):
        self.calls, self.last = self.calls + 1, x
        return torch.stack([torch.zeros_like(self.margin), self.margin])[None]


def blob(size: int, rows: slice, cols: slice) -> np.ndarray:
    m = np.full((size, size), -1.0)
    m[rows, cols] = 1.0
    return m


def frame(index: int, H: int = 120, W: int = 160) -> Frame:
    rgb = np.random.default_rng(index).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return Frame(index, index / 15, rgb, np.ones((H, W), np.float32), np.eye(3))


# -- the network -------------------------------------------------------------------------------------
def test_network_has_exactly_the_published_keys_and_shapes():
    own = {"deeplab." + k: list(v.shape) for k, v in DeepLabV3().state_dict().items()}
    assert list(own) == list(MANIFEST)  # the same keys, in the same order
    assert own == MANIFEST


def test_same_output_as_torchvision(net):
    from torchvision_cpu import torchvision_imported

    with torchvision_imported("torchvision.models.segmentation") as (segmentation, why):
        if segmentation is None:  # not installed, or a build that does not load next to this torch
            pytest.skip(f"torchvision does not import here: {why}")
        _compare_with_torchvision(net, segmentation.deeplabv3_resnet50)


def _compare_with_torchvision(net, deeplabv3_resnet50):
    ref = deeplabv3_resnet50(weights=None, weights_backbone=None, num_classes=2, aux_loss=False).eval()
    ref.load_state_dict(net.state_dict(), strict=True)
    x = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        ours, theirs = net(x), ref(x)["out"]
    assert ours.shape == (1, 2, 64, 64) and torch.isfinite(ours).all() and ours.std() > 1e-3
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)


# -- pre-processing ----------------------------------------------------------------------------------
def test_preprocess_is_rgb_imagenet_normalised_256():
    quad = np.zeros((512, 512, 3), np.uint8)  # red | green over blue | white
    quad[:256, :256] = (255, 0, 0)
    quad[:256, 256:] = (0, 255, 0)
    quad[256:, :256] = (0, 0, 255)
    quad[256:, 256:] = (255, 255, 255)
    x = preprocess(quad)
    assert x.shape == (3, 256, 256) and x.dtype == np.float32
    mean, std = np.array(MEAN), np.array(STD)
    for (r, c), rgb in {(0, 0): (1, 0, 0), (0, 255): (0, 1, 0), (255, 0): (0, 0, 1), (255, 255): (1, 1, 1)}.items():
        np.testing.assert_allclose(x[:, r, c], (np.array(rgb) - mean) / std, atol=1e-6)
    # any frame size comes out 256 × 256; a uniform colour stays exact
    grey = preprocess(np.full((480, 640, 3), 51, np.uint8))
    assert grey.shape == (3, 256, 256)
    np.testing.assert_allclose(grey, np.broadcast_to(((0.2 - mean) / std)[:, None, None], grey.shape), atol=1e-6)


# -- the loader ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def blank():
    return DeepLabV3()


def test_loader_reads_lightning_and_plain_state_dicts(tmp_path, blank):
    state = random_state()
    torch.save({k.removeprefix("deeplab."): v for k, v in state.items()}, tmp_path / "plain.pth")
    torch.save(state, tmp_path / "prefixed.pth")
    for path in (tmp_path / "plain.pth", tmp_path / "prefixed.pth"):  # the Lightning format: `net`
        for v in blank.state_dict().values():
            v.zero_()
        load_checkpoint(blank, str(path))
        for k, v in blank.state_dict().items():
            assert torch.equal(v, state["deeplab." + k]), (path.name, k)


def _refusal(path, model) -> str:
    with pytest.raises(HandModelUnavailable) as e:
        load_checkpoint(model, str(path))
    assert str(path) in str(e.value) and "hands.checkpoint" in str(e.value)
    return str(e.value)


class Opaque:
    """Not a tensor: weights_only must refuse to unpickle it."""


def test_loader_refuses_what_is_not_the_weights(tmp_path, blank):
    refusal = functools.partial(_refusal, model=blank)
    state = random_state()
    state["deeplab.backbone.conv1.weightx"] = state.pop("deeplab.backbone.conv1.weight")  # a wrong key
    state["deeplab.classifier.4.weight"] = torch.zeros(21, 256, 1, 1)  # a wrong shape: 21 VOC classes
    state.update({f"deeplab.aux_classifier.{i}.weight": torch.zeros(1) for i in range(4)})  # an aux head
    torch.save({"state_dict": state}, tmp_path / "wrong.ckpt")
    msg = refusal(tmp_path / "wrong.ckpt")
    assert "1 missing key(s): deeplab.backbone.conv1.weight;" in msg
    assert ("5 unexpected key(s): deeplab.backbone.conv1.weightx, deeplab.aux_classifier.0.weight, "
            "deeplab.aux_classifier.1.weight (and 2 more)") in msg
    assert "1 shape mismatch(es): deeplab.classifier.4.weight [21, 256, 1, 1] (expected [2, 256, 1, 1])" in msg

    torch.save({"state_dict": {"deeplab.classifier.4.bias": torch.zeros(2)}, "hparams": Opaque()},
               tmp_path / "pickled.ckpt")
    assert "weights-only checkpoint: it holds a pickled test_hands_deeplab.Opaque" in refusal(tmp_path / "pickled.ckpt")
    (tmp_path / "empty.ckpt").write_bytes(b"")
    assert "empty" in refusal(tmp_path / "empty.ckpt")
    (tmp_path / "notes.txt").write_text("these are not weights\n")
    assert "not a PyTorch checkpoint" in refusal(tmp_path / "notes.txt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    assert "holds a list, not a state dict" in refusal(tmp_path / "list.pt")
    assert "is a directory" in refusal(tmp_path)
    assert "no such file" in refusal(tmp_path / "absent.ckpt")


def test_unset_checkpoint_asks_for_one():
    with pytest.raises(HandModelUnavailable, match=r"set hands.checkpoint=PATH"):
        make_hand_detector("deeplab", False)


def test_factory_chooses_deeplab_when_a_checkpoint_is_set(ckpt):
    cfg = EstimatorConfig()
    cfg.hands.checkpoint, cfg.hands.cpu_stride, cfg.models.device = str(ckpt), 4, "cpu"
    det = make_hand_detector("auto", False, cfg=cfg)
    assert isinstance(det, DeepLabHands) and det.stride == 4 and det.device.type == "cpu"
    assert det.model is None  # loaded on the first frame
    assert make_hand_detector("auto", True, cfg=cfg).name == "oracle"
    assert make_hand_detector("auto", False).name == "skin"


def test_importing_the_hands_package_does_not_import_torch():
    code = "import sys, estimator.hands, streamer.cli; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


# -- the detector ----------------------------------------------------------------------------------------
def test_mask_is_class_1_over_0_resized_to_the_frame():
    stub = Stub(blob(64, slice(16, 48), slice(16, 48)))  # the middle half of the model's view
    det = DeepLabHands(model=stub, device="cpu", input_size=64)
    f = frame(0)
    m = det(f)
    assert m.shape == (120, 160) and m.dtype == bool
    assert m[32:88, 42:118].all() and not m[:28].any() and not m[92:].any()
    assert not m[:, :38].any() and not m[:, 122:].any()
    assert stub.last.shape == (1, 3, 64, 64) and stub.last.dtype == torch.float32
    np.testing.assert_allclose(stub.last[0].numpy(), preprocess(f.rgb, 64))
    inverse = DeepLabHands(model=Stub(-blob(64, slice(16, 48), slice(16, 48))), device="cpu", input_size=64)
    assert np.array_equal(inverse(f), ~m)  # class 0 winning is background


def test_hand_signal_and_filters_apply_to_its_mask():
    cfg = EstimatorConfig()
    cfg.hands.detector = "deeplab"
    cases = {"reaching in": (blob(64, slice(20, 44), slice(20, 44)), True),
             "resting at the border": (blob(64, slice(56, 64), slice(0, 64)), False),  # min_reach
             "a speck": (blob(64, slice(30, 32), slice(30, 32)), False)}  # min_area
    for name, (margin, visible) in cases.items():
        det = DeepLabHands(model=Stub(margin), device="cpu", cpu_stride=1, input_size=64)
        fe = FrontEnd(cfg, det, make_tracker(cfg.tracking))
        out = fe.step(frame(0))
        assert out.hand_mask.shape == (120, 160)
        assert bool(out.hand_raw) is visible, name
        assert hand_signal(out.hand_mask, cfg.hands.min_area, cfg.hands.min_reach) is visible


def test_cpu_stride_holds_the_mask_between_passes():
    stub = Stub(blob(64, slice(16, 48), slice(16, 48)))
    det = DeepLabHands(model=stub, device="cpu", cpu_stride=3, input_size=64)
    runs = []
    for i in range(8):
        det(frame(i))
        runs.append(stub.calls)
    assert runs == [1, 1, 1, 2, 2, 2, 3, 3]  # frames 0, 3, 6
    det(frame(9))  # frame 8 dropped: 9 - 6 ≥ 3
    assert stub.calls == 4
    det(frame(0))  # a new stream
    assert stub.calls == 5
    det(frame(1, H=60, W=80))  # another frame size
    assert stub.calls == 6
    held = det(frame(2, H=60, W=80))
    held[:] = False  # a copy: the caller may change it
    assert det(frame(3, H=60, W=80)).any()


def test_random_checkpoint_on_rendered_frames(ckpt):
    cfg = EstimatorConfig()
    cfg.hands.checkpoint, cfg.hands.cpu_stride, cfg.models.device = str(ckpt), 2, "cpu"
    det = make_hand_detector("deeplab", True, cfg=cfg)
    det.input_size = 64  # the published 256 in the CLI test; small here for speed
    assert det.model is None  # loaded on the first frame
    model = det.load()
    assert not model.training and next(model.parameters()).dtype == torch.float32
    passes = []
    model.register_forward_hook(lambda mod, args, out: passes.append(tuple(out.shape)))
    scene = Scene()
    masks = [det(scene.frame(t)) for t in range(3)]
    assert passes == [(1, 2, 64, 64)] * 2  # frames 0 and 2
    for m in masks:
        assert m.shape == scene.frame(0).rgb.shape[:2] and m.dtype == bool
    assert np.array_equal(masks[0], masks[1])  # held


# -- the CLI ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_seq(tmp_path_factory) -> Path:
    from streamer.synth import generate

    return generate(tmp_path_factory.mktemp("synth") / "kitchen_tiny", frames=6, size=(64, 48), progress=False)


def test_cli_without_a_checkpoint_exits_2(tiny_seq, capsys):
    from streamer.cli import main

    assert main(["--quiet", "run", str(tiny_seq), "hands.detector=deeplab"]) == 2
    err = capsys.readouterr().err
    assert "hands.checkpoint=PATH" in err


def test_cli_with_a_broken_checkpoint_exits_2(tiny_seq, tmp_path, capsys):
    from streamer.cli import main

    bad = tmp_path / "bad.ckpt"
    bad.write_text("not weights")
    assert main(["--quiet", "run", str(tiny_seq), "hands.detector=deeplab", f"hands.checkpoint={bad}"]) == 2
    assert str(bad) in capsys.readouterr().err


def test_cli_runs_end_to_end_with_a_random_checkpoint(tiny_seq, ckpt, tmp_path):
    from streamer.cli import main

    results = tmp_path / "results.json"
    assert main(["--quiet", "run", str(tiny_seq), "--results", str(results), "hands.detector=deeplab",
                 f"hands.checkpoint={ckpt}", "models.device=cpu", "hands.cpu_stride=5"]) == 0
    assert json.loads(results.read_text())["frames"] == 6
