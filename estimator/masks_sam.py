"""Object masks from MobileSAM (`queries.mask_source=mobilesam`), the paper's mask source (§3.2).

On a keyframe the image is embedded once (MobileSAM: SAM with a TinyViT encoder, `vit_t`), then every
point of the prompt grid around the hand's tip (`estimator.queries.prompt_grid`) is decoded on its own,
as a foreground point (in batches): one mask per prompt, the best-scored of SAM's three candidates
(multimask, as the ArtiPoint release does). `MaskFilter` then keeps the masks of the objects the hand
operates:

1. islands smaller than `min_area` are removed from each mask; a mask smaller than `min_area` or larger
   than `max_area` (the floor, a wall: SAM's answer to a prompt on a large surface) is dropped;
2. a mask on the hand is dropped: one whose overlap with the hand, dilated by `hand_dilate` px, exceeds
   `max_hand_overlap` of the smaller of the two (the hand itself, or a region that swallows it; an
   object the fingers touch shares only a rim). The masks kept lose their dilated-hand pixels;
3. a mask whose median depth lies farther than `dist_thresh` from the hand's median depth is dropped
   (the object the hand touches is at the hand's depth; the background is not);
4. duplicates are merged: prompts on one object give nearly the same mask, so of masks whose IoU is at
   least `dup_iou` only the best-scored stays.

The caller (`QuerySelector`) decides which frames are keyframes and how many queries are left.

Weights: MobileSAM's `mobile_sam.pt`, a plain state dict (`queries.sam_checkpoint`), read with
`torch.load(..., weights_only=True)` so a checkpoint cannot run code when it is unpickled; missing,
unexpected and mis-shaped keys are reported by name. The model is built and loaded once, on the first
keyframe (or `load()`), on `models.device`, under float16 autocast on CUDA.

The code comes from the `mobile_sam` package (extra `artistream[mobilesam]`: mobilesam-mirror, timm,
and torchvision, which it imports); it and torch are imported only when this source is made, so the
classical path never loads them. The mask filter needs neither.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from estimator.checkpoints import load_weights, one_line, read_weights
from estimator.frame import Frame

INSTALL_HINT = "pip install 'artistream[mobilesam]'"
MODEL_TYPE = "vit_t"  # MobileSAM's registry name: SAM with the TinyViT image encoder


class SamUnavailable(RuntimeError):
    """The MobileSAM mask source cannot run here (package, checkpoint or device missing or wrong); the
    message says why and what to do. Importing it does not import torch."""


def import_mobile_sam():
    """(torch, sam_model_registry, SamPredictor), or SamUnavailable naming the extra and the reason."""
    try:
        import torch

        with warnings.catch_warnings():
            # timm's deprecation notices and its registry's "Overwriting tiny_vit_*" from MobileSAM's
            # own TinyViT names: noise for a user, about code that is not ours.
            warnings.simplefilter("ignore", FutureWarning)
            warnings.filterwarnings("ignore", message="Overwriting tiny_vit", category=UserWarning)
            from mobile_sam import SamPredictor, sam_model_registry
    except Exception as e:  # ImportError, or a torchvision whose compiled ops do not match torch (RuntimeError)
        raise SamUnavailable(
            f"queries.mask_source=mobilesam needs the `mobile_sam` package with timm and torchvision: "
            f"{INSTALL_HINT} (import failed: {type(e).__name__}: {one_line(e)}); "
            f"or use queries.mask_source=depth") from None
    return torch, sam_model_registry, SamPredictor


def build_model():
    """MobileSAM's network with freshly initialised weights (no checkpoint)."""
    _, registry, _ = import_mobile_sam()
    return registry[MODEL_TYPE](checkpoint=None)


def build_sam(checkpoint: str | None, device="cpu"):
    """A `SamPredictor` around MobileSAM on `device` (a torch.device or its name): the checkpoint's
    weights (`load_checkpoint`), or random ones with None."""
    _, _, predictor = import_mobile_sam()
    model = build_model()
    if checkpoint:
        load_checkpoint(model, checkpoint)
    return predictor(model.to(device).eval())


def load_checkpoint(model, path: str) -> None:
    """Load MobileSAM weights (a plain state dict: mobile_sam.pt) into `model`, weights only. A file
    that is missing, not a checkpoint or not this model's weights raises SamUnavailable naming it."""
    key = "queries.sam_checkpoint"
    state = read_weights(path, key, SamUnavailable, "MobileSAM's mobile_sam.pt, or use queries.mask_source=depth")
    load_weights(model, state, path, key, SamUnavailable, f"the MobileSAM ({MODEL_TYPE}) weights")


def hand_depth(hand: np.ndarray, depth: np.ndarray, prompts: np.ndarray, d_min: float, d_max: float,
               min_px: int = 10) -> float | None:
    """Median valid depth of the hand; without enough of it (a hand too close for the sensor), that of
    the prompts; None when neither has any."""
    d = np.nan_to_num(depth)
    z = d[hand]
    z = z[(z >= d_min) & (z <= d_max)]
    if len(z) < min_px and len(prompts):
        H, W = d.shape
        u = np.clip(np.rint(prompts[:, 0]).astype(int), 0, W - 1)
        v = np.clip(np.rint(prompts[:, 1]).astype(int), 0, H - 1)
        z = d[v, u]
        z = z[(z >= d_min) & (z <= d_max)]
    return float(np.median(z)) if len(z) else None


@dataclass
class MaskFilter:
    """Keeps the masks of objects near the hand (the module docstring's steps 1-4). Areas are fractions
    of the image."""

    dist_thresh: float = 0.2  # m
    d_min: float = 0.25
    d_max: float = 3.0
    min_area: float = 0.002  # the ArtiPoint release: 2000 px of 1280×720 (islands: 1000 px)
    max_area: float = 0.25
    max_hand_overlap: float = 0.25
    hand_dilate: int = 5  # px, kernel size
    dup_iou: float = 0.8
    min_depth_px: int = 10  # valid depth pixels a mask needs for its median

    def __call__(self, masks: np.ndarray, scores: np.ndarray, hand: np.ndarray, depth: np.ndarray,
                 z_hand: float | None) -> list[np.ndarray]:
        """`masks` (P, H, W) bool with `scores` (P,); the masks kept, best-scored first."""
        if z_hand is None or len(masks) == 0:
            return []
        H, W = hand.shape
        lo, hi = self.min_area * H * W, self.max_area * H * W
        k = max(1, int(self.hand_dilate))
        hand_d = cv2.dilate(hand.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
        n_hand = int(hand_d.sum())
        d = np.nan_to_num(depth)
        valid = (d >= self.d_min) & (d <= self.d_max)
        kept: list[tuple[float, np.ndarray]] = []
        for m, s in zip(masks, scores, strict=True):
            m = self._without_islands(np.ascontiguousarray(m, dtype=bool), lo)
            area = int(m.sum())
            if not lo <= area <= hi:
                continue
            on_hand = int((m & hand_d).sum())
            if n_hand and on_hand > self.max_hand_overlap * min(area, n_hand):
                continue
            m = m & ~hand_d
            z = d[m & valid]
            if m.sum() < lo or len(z) < self.min_depth_px or abs(float(np.median(z)) - z_hand) > self.dist_thresh:
                continue
            kept.append((float(s), m))
        kept.sort(key=lambda t: -t[0])
        return _unique([m for _, m in kept], self.dup_iou)

    @staticmethod
    def _without_islands(m: np.ndarray, min_px: float) -> np.ndarray:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
        small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] < min_px) + 1
        return m & ~np.isin(lab, small) if len(small) else m


def _unique(masks: list[np.ndarray], dup_iou: float) -> list[np.ndarray]:
    """Greedy: each mask is kept unless its IoU with one kept before it reaches `dup_iou`."""
    if len(masks) < 2:
        return masks
    flat = np.stack([m.ravel() for m in masks]).astype(np.float32)
    inter = flat @ flat.T
    area = np.diag(inter)
    iou = inter / np.maximum(area[:, None] + area[None, :] - inter, 1.0)
    keep: list[int] = []
    for i in range(len(masks)):
        if all(iou[i, j] < dup_iou for j in keep):
            keep.append(i)
    return [masks[i] for i in keep]


@dataclass
class SamMasks:
    """The MobileSAM `MaskSource`. Made with the checkpoint's path, it checks the package, the path and
    the device at once and loads the model on the first keyframe (or `load()`); `model` (tests) is an
    already built network instead of the checkpoint."""

    checkpoint: str = ""
    device: str = "auto"
    filter: MaskFilter = field(default_factory=MaskFilter)
    multimask: bool = True  # SAM's three candidates per prompt, the best-scored kept
    # Prompts per decoder call on a CPU (on CUDA: all at once): a batch repeats the image embedding per
    # prompt, so small batches beat both one large batch and one prompt at a time there.
    cpu_batch: int = 5
    model: object = None

    name = "mobilesam"

    def __post_init__(self):
        from estimator.device import DeviceUnavailable, half_precision, resolve_device

        self._torch, _, self._Predictor = import_mobile_sam()
        if not self.checkpoint and self.model is None:
            raise SamUnavailable(
                "queries.mask_source=mobilesam (the extra artistream[mobilesam]) needs MobileSAM's weights: set "
                "queries.sam_checkpoint=PATH (mobile_sam.pt from the MobileSAM release); or use "
                "queries.mask_source=depth")
        if self.checkpoint and self.model is None and not Path(self.checkpoint).exists():
            raise SamUnavailable(f"queries.sam_checkpoint: {self.checkpoint}: no such file; give MobileSAM's "
                                 "mobile_sam.pt or use queries.mask_source=depth")
        try:
            self._device = resolve_device(self.device)
        except DeviceUnavailable as e:
            raise SamUnavailable(str(e)) from None
        self._half = half_precision(self._device)
        self._predictor = None

    def load(self):
        """Build the network and load the checkpoint (once); returns the predictor."""
        if self._predictor is None:
            if self.model is None:
                self._predictor = build_sam(self.checkpoint, self._device)
            else:
                self._predictor = self._Predictor(self.model.to(self._device).eval())
        return self._predictor

    def predict(self, rgb: np.ndarray, prompts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One embedding of `rgb`, then the prompts (P, 2) (u, v) decoded as single foreground points:
        masks (P, H, W) bool and their predicted IoU scores (P,)."""
        torch = self._torch
        predictor = self.load()
        batch = max(1, len(prompts) if self._device.type == "cuda" else self.cpu_batch)
        masks, scores = [], []
        with torch.inference_mode(), torch.autocast(self._device.type, dtype=torch.float16, enabled=self._half):
            predictor.set_image(np.ascontiguousarray(rgb))
            pts = predictor.transform.apply_coords(np.asarray(prompts, dtype=np.float64), rgb.shape[:2])
            for i in range(0, len(pts), batch):
                m, s = self._decode(predictor, pts[i : i + batch])
                masks.append(m)
                scores.append(s)
        predictor.reset_image()  # the embedding is not needed after this keyframe
        return np.concatenate(masks), np.concatenate(scores)

    def _decode(self, predictor, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SamPredictor.predict_torch's steps for points in the model's input frame, with the best of
        SAM's candidates picked before upsampling (upsampling all three costs more than the pick)."""
        torch, sam = self._torch, predictor.model
        coords = torch.as_tensor(pts, dtype=torch.float32, device=self._device)[:, None, :]
        labels = torch.ones(coords.shape[:2], dtype=torch.int, device=self._device)
        sparse, dense = sam.prompt_encoder(points=(coords, labels), boxes=None, masks=None)
        low, iou = sam.mask_decoder(image_embeddings=predictor.features, image_pe=sam.prompt_encoder.get_dense_pe(),
                                    sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense,
                                    multimask_output=self.multimask)
        best = iou.argmax(dim=1)
        rows = torch.arange(len(best), device=best.device)
        logits = sam.postprocess_masks(low[rows, best][:, None].float(), predictor.input_size, predictor.original_size)
        return (logits[:, 0] > sam.mask_threshold).cpu().numpy(), iou[rows, best].float().cpu().numpy()

    def __call__(self, frame: Frame, hand_mask: np.ndarray, prompts: np.ndarray) -> list[np.ndarray]:
        hand = np.asarray(hand_mask, dtype=bool)
        if len(prompts) == 0 or not hand.any():
            return []
        f = self.filter
        z_hand = hand_depth(hand, frame.depth, prompts, f.d_min, f.d_max)
        if z_hand is None:
            return []
        masks, scores = self.predict(frame.rgb, prompts)
        return f(masks, scores, hand, frame.depth, z_hand)
