"""MobileSAM object masks (`queries.mask_source=mobilesam`): the mask filter on hand-made masks with
known answers and the install message (no package needed); the checkpoint loader's refusals and
MobileSAM's network with random weights on one generated frame (need `mobile_sam`, imported here with
tests/torchvision_cpu.py's workaround; skipped when even that fails). No trained weights exist here,
so no mask quality is tested."""

import sys

import cv2
import numpy as np
import pytest
import torch
from torchvision_cpu import mobile_sam_imported

from estimator.config import QueriesConfig
from estimator.frame import Frame
from estimator.masks_sam import INSTALL_HINT, MaskFilter, SamMasks, SamUnavailable, hand_depth
from estimator.queries import QuerySelector, hand_tip, make_mask_source

H, W = 100, 120


def scene():
    """Hand (depth 1.0) at rows 40-59, cols 50-69; an object right of it touching it (1.05 m); a second
    object lower left (0.9 m); the rest a wall at 2.0 m."""
    depth = np.full((H, W), 2.0, np.float32)
    hand = np.zeros((H, W), bool)
    hand[40:60, 50:70] = True
    depth[hand] = 1.0
    obj = np.zeros((H, W), bool)
    obj[20:80, 70:110] = True
    depth[obj] = 1.05
    obj2 = np.zeros((H, W), bool)
    obj2[65:90, 20:45] = True
    depth[obj2] = 0.9
    return hand, depth, obj, obj2


def box(r0, r1, c0, c1):
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def test_filter_keeps_objects_at_the_hand_drops_hand_far_small_and_duplicates():
    hand, depth, obj, obj2 = scene()
    with_island = obj | box(2, 4, 2, 4)  # a 4 px island far from the object
    candidates = {
        "object": (with_island, 0.9),
        "duplicate": (obj | box(20, 80, 68, 70), 0.8),  # the object and 2 columns more: IoU 0.95
        "hand": (hand, 0.95),
        "hand and object": (hand | obj, 0.99),  # swallows the hand
        "wall": (box(0, 15, 0, 60), 0.97),  # at 2.0 m, 1 m behind the hand
        "tiny": (box(5, 7, 100, 102), 0.99),
        "everything": (np.ones((H, W), bool), 0.99),
        "second object": (obj2, 0.5),
    }
    masks = np.stack([m for m, _ in candidates.values()])
    scores = np.array([s for _, s in candidates.values()])
    z = hand_depth(hand, depth, np.zeros((0, 2)), 0.25, 3.0)
    assert z == 1.0
    kept = MaskFilter(dist_thresh=0.2, hand_dilate=5)(masks, scores, hand, depth, z)
    hand_d = cv2.dilate(hand.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    assert len(kept) == 2  # best-scored first
    np.testing.assert_array_equal(kept[0], obj & ~hand_d)  # island gone, the hand's rim cut
    np.testing.assert_array_equal(kept[1], obj2)
    assert all(m.shape == (H, W) and m.dtype == bool for m in kept)


def test_filter_depth_threshold_and_hand_overlap_are_the_knobs():
    hand, depth, obj, obj2 = scene()
    masks, scores = np.stack([obj, obj2]), np.array([0.9, 0.5])
    # obj2 lies 0.1 m in front of the hand, obj 0.05 m behind: a 0.07 m threshold keeps only obj.
    kept = MaskFilter(dist_thresh=0.07)(masks, scores, hand, depth, 1.0)
    assert len(kept) == 1 and kept[0][50, 90]
    # A mask a third on the hand is dropped at max_hand_overlap 0.25, kept at 0.5.
    third = box(40, 60, 60, 90)  # 10 of its 30 columns on the hand
    assert MaskFilter(max_hand_overlap=0.25)(third[None], np.ones(1), hand, depth, 1.0) == []
    assert len(MaskFilter(max_hand_overlap=0.5, dist_thresh=1.0)(third[None], np.ones(1), hand, depth, 1.0)) == 1
    assert MaskFilter()(masks, scores, hand, depth, None) == []  # no hand depth: nothing is near it


def test_hand_depth_falls_back_to_the_prompts():
    hand, depth, _, _ = scene()
    depth[hand] = np.nan  # a hand too close for the sensor
    # Three on the object, one on the wall, one off the image (clipped to its border: the wall).
    prompts = np.array([[90.0, 50.0], [80.0, 30.0], [100.0, 70.0], [5.0, 5.0], [-3.0, 60.0]])
    assert hand_depth(hand, depth, prompts, 0.25, 3.0) == pytest.approx(1.05)
    assert hand_depth(hand, np.zeros_like(depth), prompts, 0.25, 3.0) is None


def test_missing_package_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mobile_sam", None)  # import mobile_sam -> ImportError
    with pytest.raises(SamUnavailable) as e:
        make_mask_source(QueriesConfig(mask_source="mobilesam", sam_checkpoint="/w/mobile_sam.pt"), 0.25, 3.0)
    msg = str(e.value)
    assert "artistream[mobilesam]" in msg and INSTALL_HINT in msg and "queries.mask_source=depth" in msg
    assert "import failed: ModuleNotFoundError" in msg  # the reason, on one line
    assert isinstance(e.value, RuntimeError)


def test_cli_without_the_package_exits_2(monkeypatch, tum_seq, capsys):
    from streamer.cli import main

    monkeypatch.setitem(sys.modules, "mobile_sam", None)
    assert main(["--quiet", "run", str(tum_seq), "--rerun", "none", "queries.mask_source=mobilesam",
                 "queries.sam_checkpoint=/w/mobile_sam.pt"]) == 2
    err = capsys.readouterr().err
    assert "queries.mask_source=mobilesam" in err and INSTALL_HINT in err


# -- the package, with random weights ---------------------------------------------------------------

@pytest.fixture(scope="module")
def sam():
    """`mobile_sam` imported (with the workaround where needed), one thread; afterwards the modules the
    workaround imported are forgotten, so later tests see this machine's torchvision as it is."""
    with mobile_sam_imported() as (module, why):
        if module is None:
            pytest.skip(f"mobile_sam does not import, even with tests/torchvision_cpu.py: {why}")
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # the test machine is small and shared
        yield module
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def weights(sam, tmp_path_factory):
    """A random vit_t state dict in the published format (torch.save(model.state_dict())), one bias
    set to a known value so a load is visible."""
    from estimator.masks_sam import build_model

    torch.manual_seed(0)
    model = build_model()
    with torch.no_grad():
        model.mask_decoder.iou_prediction_head.layers[0].bias.fill_(0.125)
    path = tmp_path_factory.mktemp("sam") / "mobile_sam.pt"
    sd = model.state_dict()
    torch.save(sd, path)
    return path, sd


BIAS = "mask_decoder.iou_prediction_head.layers.0.bias"


def test_checkpoint_loads_through_make_mask_source(weights):
    path, sd = weights
    src = make_mask_source(QueriesConfig(mask_source="mobilesam", sam_checkpoint=str(path)), 0.25, 3.0, device="cpu")
    assert isinstance(src, SamMasks) and src._predictor is None  # loaded on the first keyframe
    model = src.load().model
    assert torch.all(model.state_dict()[BIAS] == 0.125)
    for k, v in model.state_dict().items():
        assert torch.equal(v, sd[k]), k
    assert src.load().model is model  # once
    from estimator.masks_sam import build_sam

    assert torch.all(build_sam(str(path), "cpu").model.state_dict()[BIAS] == 0.125)  # as `bench models` builds it


def test_checkpoint_refusals_name_the_file(weights, tmp_path):
    from estimator.masks_sam import build_model, load_checkpoint

    _, sd = weights
    model = build_model()

    def refused(payload, name="bad.pt"):
        path = tmp_path / name
        if isinstance(payload, bytes):
            path.write_bytes(payload)
        else:
            torch.save(payload, path)
        with pytest.raises(SamUnavailable) as e:
            load_checkpoint(model, str(path))
        assert f"queries.sam_checkpoint: {path}" in str(e.value)
        return str(e.value)

    renamed = {("decoder.oops" if k == BIAS else k): v for k, v in sd.items()}
    msg = refused(renamed)
    assert f"1 missing key(s): {BIAS}" in msg and "1 unexpected key(s): decoder.oops" in msg
    msg = refused({**sd, BIAS: torch.zeros(7)})
    assert f"1 shape mismatch(es): {BIAS} [7] (expected [256])" in msg
    assert "weights-only" in refused({**sd, "cfg": Exotic()})  # a pickled object is not unpickled
    assert "holds a Tensor, not a state dict" in refused(torch.zeros(3))
    assert "not a PyTorch checkpoint" in refused(b"not a checkpoint at all")
    with pytest.raises(SamUnavailable, match=r"queries.sam_checkpoint: .*missing.pt: no such file"):
        SamMasks(checkpoint=str(tmp_path / "missing.pt"), device="cpu")


class Exotic:
    pass


def test_no_checkpoint_or_device_names_the_key(sam):
    with pytest.raises(SamUnavailable, match=r"set queries.sam_checkpoint=PATH"):
        make_mask_source(QueriesConfig(mask_source="mobilesam"), 0.25, 3.0)
    if not torch.cuda.is_available():
        with pytest.raises(SamUnavailable, match=r"models.device=cuda"):
            SamMasks(checkpoint=__file__, device="cuda")


def test_one_batch_and_one_prompt_at_a_time_agree(weights):
    """CUDA decodes all prompts in one batch, a CPU a few at a time: the same masks and scores."""
    src = SamMasks(str(weights[0]), device="cpu")
    predictor = src.load()
    rgb = np.random.default_rng(3).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    with torch.inference_mode():
        predictor.set_image(rgb)
        pts = predictor.transform.apply_coords(np.array([[10.0, 10.0], [40.0, 30.0], [70.0, 50.0]]), (60, 80))
        masks, scores = src._decode(predictor, pts)
        singles = [src._decode(predictor, p[None]) for p in pts]
    assert masks.shape == (3, 60, 80) and masks.dtype == bool
    assert np.mean(masks == np.concatenate([m for m, _ in singles])) > 0.999
    np.testing.assert_allclose(scores, np.concatenate([s for _, s in singles]), rtol=1e-4, atol=1e-5)


@pytest.fixture(scope="module")
def keyframe(tmp_path_factory):
    """Frame 45 of a small generated sequence: the hand on a cabinet."""
    from streamer.sources import open_source
    from streamer.synth import generate

    seq = generate(tmp_path_factory.mktemp("synth") / "seq", frames=150, size=(128, 96), seed=0, progress=False)
    frame = open_source(seq)[45]
    assert frame.hand_mask.sum() > 500
    return frame


def test_random_weights_on_a_generated_frame(weights, keyframe):
    """One embedding, 9 prompts, through QuerySelector as the front-end calls it. The untrained network's
    masks are speckle that the default filter rejects (islands, areas); a lenient filter keeps them, so
    the path from the network to the selector is exercised: frame-sized bool masks, exactly the filter's
    choice among the raw masks, off the hand."""
    path, _ = weights
    cfg = QueriesConfig(mask_source="mobilesam", sam_checkpoint=str(path), prompt_points=9)
    src = make_mask_source(cfg, 0.25, 3.0, device="cpu")
    src.filter = MaskFilter(min_area=0.0, max_area=1.0, dist_thresh=5.0, max_hand_overlap=1.0, dup_iou=1.01)
    raw = []
    predict = src.predict

    def spy(rgb, prompts):
        raw.append((prompts, *predict(rgb, prompts)))
        return raw[-1][1:]

    src.predict = spy
    f: Frame = keyframe
    gray = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    q = QuerySelector(cfg, mask_source=src).select(f, gray, f.hand_mask, budget=100)
    assert len(raw) == 1
    prompts, masks, scores = raw[0]
    assert 0 < len(prompts) <= 9 and np.array_equal(prompts, q.prompts)
    assert masks.shape == (len(prompts), 96, 128) and masks.dtype == bool
    assert scores.shape == (len(prompts),) and np.all(np.isfinite(scores))
    tip, _ = hand_tip(f.hand_mask, f.depth)
    z = hand_depth(tip, f.depth, prompts, 0.25, 3.0)
    expected = src.filter(masks, scores, tip, f.depth, z)
    assert len(q.masks) == len(expected) > 0
    for m, e in zip(q.masks, expected, strict=True):
        assert m.shape == (96, 128) and m.dtype == bool and not (m & tip).any()
        np.testing.assert_array_equal(m, e)
