"""The paper's learned hand segmenter (`hands.detector=deeplab`): DeepLabV3 with a ResNet-50 encoder.

The network (Chen et al. 2017, "Rethinking Atrous Convolution") as the ArtiPoint authors trained it:
a ResNet-50 whose last two stages trade their stride for dilation (output stride 8), an ASPP head
(atrous rates 12, 24, 36 and an image-pooling branch, 256 channels), a 3×3 conv and a 1×1 classifier
into 2 classes (0 background, 1 hand), no auxiliary head. It is written here in plain torch with the
parameter names of torchvision's `deeplabv3_resnet50`, so the authors' checkpoint (a PyTorch Lightning
`{"state_dict": ...}` whose keys carry the prefix `deeplab.`) loads with `strict=True`; torchvision is
not needed.

Input: RGB, resized to 256×256, ImageNet mean / std. A pixel is hand where the class-1 logit exceeds
the class-0 one; the logit margin is resized back to the frame (bilinear) and thresholded at 0.

The network runs on `models.device`, in half precision on CUDA. On a CPU one pass takes seconds, so
there it runs on every `cpu_stride`-th frame and its mask is held in between.

This module imports torch; `estimator.hands` imports it only when `deeplab` is chosen.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from estimator.checkpoints import load_weights, read_weights
from estimator.device import DeviceUnavailable, half_precision, resolve_device
from estimator.frame import Frame
from estimator.hands import HandModelUnavailable

INPUT_SIZE = 256  # the authors' configuration
MEAN = (0.485, 0.456, 0.406)  # ImageNet, RGB
STD = (0.229, 0.224, 0.225)
PREFIX = "deeplab."  # the network's attribute in the authors' LightningModule


# -- the network -----------------------------------------------------------------------------------
class Bottleneck(nn.Module):
    """ResNet v1.5 bottleneck: 1×1 → 3×3 (stride, dilation) → 1×1 (4× the width), plus the shortcut."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, dilation: int = 1,
                 downsample: nn.Module | None = None):
        super().__init__()
        cout = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet50Encoder(nn.Module):
    """ResNet-50 without its pooling and fc layers; `dilate[i]` replaces the stride of stage i + 2 by
    dilation (DeepLabV3 dilates stages 3 and 4: output stride 8)."""

    def __init__(self, dilate: tuple[bool, bool, bool] = (False, True, True)):
        super().__init__()
        self.inplanes, self.dilation = 64, 1
        self.conv1 = nn.Conv2d(3, 64, 7, 2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, padding=1)
        self.layer1 = self._stage(64, 3)
        self.layer2 = self._stage(128, 4, 2, dilate[0])
        self.layer3 = self._stage(256, 6, 2, dilate[1])
        self.layer4 = self._stage(512, 3, 2, dilate[2])

    def _stage(self, planes: int, blocks: int, stride: int = 1, dilate: bool = False) -> nn.Sequential:
        # The first block keeps the previous dilation; a dilated stage's stride becomes its dilation.
        previous = self.dilation
        if dilate:
            self.dilation *= stride
            stride = 1
        width = planes * Bottleneck.expansion
        downsample = None
        if stride != 1 or self.inplanes != width:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, width, 1, stride, bias=False), nn.BatchNorm2d(width))
        layers = [Bottleneck(self.inplanes, planes, stride, previous, downsample)]
        self.inplanes = width
        layers += [Bottleneck(width, planes, dilation=self.dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def _conv_bn_relu(cin: int, cout: int, kernel: int = 1, dilation: int = 1) -> list[nn.Module]:
    pad = dilation if kernel == 3 else 0
    return [nn.Conv2d(cin, cout, kernel, padding=pad, dilation=dilation, bias=False), nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True)]


class ASPPPooling(nn.Sequential):
    """The image-level branch: global average, 1×1 conv, broadcast back to the feature map."""

    def __init__(self, cin: int, cout: int):
        super().__init__(nn.AdaptiveAvgPool2d(1), *_conv_bn_relu(cin, cout))

    def forward(self, x):
        return F.interpolate(super().forward(x), size=x.shape[-2:], mode="bilinear", align_corners=False)


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: a 1×1 branch, one 3×3 branch per rate, the pooling branch,
    concatenated and projected to `cout` channels."""

    def __init__(self, cin: int, rates: tuple[int, ...] = (12, 24, 36), cout: int = 256):
        super().__init__()
        branches = [nn.Sequential(*_conv_bn_relu(cin, cout))]
        branches += [nn.Sequential(*_conv_bn_relu(cin, cout, 3, r)) for r in rates]
        self.convs = nn.ModuleList([*branches, ASPPPooling(cin, cout)])
        self.project = nn.Sequential(*_conv_bn_relu(len(self.convs) * cout, cout), nn.Dropout(0.5))

    def forward(self, x):
        return self.project(torch.cat([branch(x) for branch in self.convs], dim=1))


class DeepLabV3(nn.Module):
    """DeepLabV3-ResNet50: (N, 3, H, W) normalised RGB → (N, classes, H, W) logits."""

    def __init__(self, num_classes: int = 2):
        super().__init__()
        self.backbone = ResNet50Encoder()
        self.classifier = nn.Sequential(ASPP(2048), *_conv_bn_relu(256, 256, 3), nn.Conv2d(256, num_classes, 1))

    def forward(self, x):
        logits = self.classifier(self.backbone(x))
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)


# -- the checkpoint --------------------------------------------------------------------------------
def read_state_dict(path: str) -> tuple[dict, str]:
    """The network's state dict in the checkpoint at `path` and the key prefix it had (`deeplab.` or
    ""): the authors' Lightning checkpoint (`{"state_dict": {"deeplab.…": tensor}}`) or a plain state
    dict with or without the prefix, weights only. Anything else raises HandModelUnavailable."""
    state = read_weights(path, "hands.checkpoint", HandModelUnavailable, "hands_checkpoint.ckpt")
    if any(str(k).startswith(PREFIX) for k in state):
        # The LightningModule's other members (a loss, metrics) are not the network's.
        return {k[len(PREFIX):]: v for k, v in state.items() if str(k).startswith(PREFIX)}, PREFIX
    return dict(state), ""


def load_checkpoint(model: nn.Module, path: str) -> None:
    """Load the hand-segmentation weights at `path` into `model` (strict); what does not fit is named."""
    state, prefix = read_state_dict(path)
    load_weights(model, state, path, "hands.checkpoint", HandModelUnavailable,
                 "the DeepLabV3-ResNet50 hand weights (2 classes, no aux head)", prefix)


def preprocess(rgb: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """(H, W, 3) uint8 RGB → (3, size, size) float32, normalised with the ImageNet mean and std.
    Shrinking averages pixels (INTER_AREA), as an antialiased resize does."""
    h, w = rgb.shape[:2]
    interp = cv2.INTER_AREA if size < min(h, w) else cv2.INTER_LINEAR
    x = cv2.resize(np.ascontiguousarray(rgb), (size, size), interpolation=interp).astype(np.float32) / 255.0
    x = (x - np.float32(MEAN)) / np.float32(STD)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


class DeepLabHands:
    """The learned hand detector. The network is built and its weights loaded on the first frame;
    `model` (tests) is an already loaded network instead. On CPU it runs on every `cpu_stride`-th
    frame and the last mask is held in between; a frame index that does not increase starts a new
    stream."""

    name = "deeplab"

    def __init__(self, checkpoint: str = "", device: str = "auto", cpu_stride: int = 5,
                 input_size: int = INPUT_SIZE, model: nn.Module | None = None):
        if not checkpoint and model is None:
            raise HandModelUnavailable(
                "hands.detector=deeplab needs the hand-segmentation weights: set hands.checkpoint=PATH (the "
                "ArtiPoint authors' hands_checkpoint.ckpt, or a DeepLabV3-ResNet50 state dict); or use "
                "hands.detector=skin")
        try:
            self.device = resolve_device(device)
        except DeviceUnavailable as e:
            raise HandModelUnavailable(str(e)) from None
        self.checkpoint, self.input_size = checkpoint, int(input_size)
        self.half = half_precision(self.device)
        self.stride = max(1, int(cpu_stride)) if self.device.type == "cpu" else 1
        self.model = None if model is None else self._ready(model)
        self._mask: np.ndarray | None = None  # the last mask the network made
        self._ran = self._prev = None  # frame index of the last pass and of the last call

    def _ready(self, model: nn.Module) -> nn.Module:
        model = model.to(self.device).eval()
        return model.half() if self.half else model

    def load(self) -> nn.Module:
        """Build the network and load the checkpoint (once)."""
        if self.model is None:
            model = DeepLabV3(num_classes=2)
            load_checkpoint(model, self.checkpoint)
            self.model = self._ready(model)
        return self.model

    def segment(self, rgb: np.ndarray) -> np.ndarray:
        """One network pass: the (H, W) bool hand mask of an RGB image."""
        model = self.load()
        H, W = rgb.shape[:2]
        x = torch.from_numpy(preprocess(rgb, self.input_size))[None].to(self.device)
        with torch.inference_mode():
            logits = model(x.half() if self.half else x).float()
            margin = logits[:, 1:2] - logits[:, 0:1]  # class 1 (hand) over class 0
            margin = F.interpolate(margin, size=(H, W), mode="bilinear", align_corners=False)
            return (margin[0, 0] > 0).cpu().numpy()

    def __call__(self, frame: Frame) -> np.ndarray:
        if self._prev is not None and frame.index <= self._prev:
            self._mask = self._ran = None  # a new stream
        self._prev = frame.index
        shape = frame.rgb.shape[:2]
        if self._mask is None or self._mask.shape != shape or frame.index - self._ran >= self.stride:
            self._mask, self._ran = self.segment(frame.rgb), frame.index
        return self._mask.copy()
