"""`artistream bench models`: the learned models' time per call at the paper's input sizes, on
`models.device`, with random weights (the configured checkpoint's weights time the same). Prints JSON.

    deeplab      one 256×256 RGB frame through DeepLabV3-ResNet50 (the hand mask)
    mobilesam    one image embedding (1024 on the long side) and one point-prompt decode
    cotracker3   one online window call: 16 frames at 384×512, 100 queries

A model whose package does not import here is reported as skipped, with the reason."""

from __future__ import annotations

import statistics
import time


def _median_ms(fn, repeats: int, sync) -> dict:
    fn()  # warm-up: allocation, cuDNN autotuning
    sync()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        runs.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(runs), "runs_ms": [round(r, 1) for r in runs]}


def _deeplab(torch, device, half: bool, repeats: int, sync) -> dict:
    from estimator.hands.deeplab import INPUT_SIZE, DeepLabV3

    model = DeepLabV3().to(device).eval()
    x = torch.randn(1, 3, INPUT_SIZE, INPUT_SIZE, device=device)
    if half:
        model, x = model.half(), x.half()
    with torch.inference_mode():
        return {"input": [INPUT_SIZE, INPUT_SIZE], **_median_ms(lambda: model(x), repeats, sync)}


def _mobilesam(torch, device, half: bool, repeats: int, sync) -> dict:
    import numpy as np

    from estimator.masks_sam import build_sam

    predictor = build_sam(None, device)  # random weights
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    point = np.array([[320.0, 240.0]])
    with torch.inference_mode():
        embed = _median_ms(lambda: predictor.set_image(rgb), repeats, sync)
        decode = _median_ms(lambda: predictor.predict(point_coords=point, point_labels=np.ones(1),
                                                      multimask_output=False), repeats, sync)
    return {"input": [1024, 1024], "embed": embed, "decode": decode}


def _cotracker(torch, device, half: bool, repeats: int, sync) -> dict:
    from cotracker.predictor import CoTrackerOnlinePredictor

    model = CoTrackerOnlinePredictor(checkpoint=None, window_len=16).model.to(device).eval()
    H, W = model.model_resolution
    video = torch.rand(1, 16, 3, H, W, device=device) * 255
    queries = torch.cat([torch.zeros(1, 100, 1), torch.rand(1, 100, 2) * torch.tensor([W, H])], -1).to(device)

    def call():
        model.init_video_online_processing()
        model(video=video, queries=queries, iters=6, is_online=True)

    with torch.inference_mode():
        return {"input": [H, W], "window": 16, "queries": 100, **_median_ms(call, repeats, sync)}


MODELS = {"deeplab": _deeplab, "mobilesam": _mobilesam, "cotracker3": _cotracker}


def bench_models(device_spec: str = "auto", repeats: int = 3, names=tuple(MODELS)) -> dict:
    import torch

    from estimator.device import half_precision, resolve_device

    device = resolve_device(device_spec)
    half = half_precision(device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    out = {"device": str(device), "torch": torch.__version__, "threads": torch.get_num_threads(),
           "half_precision": half, "repeats": repeats}
    from estimator.hands import HandModelUnavailable
    from estimator.masks_sam import SamUnavailable

    for name in names:
        try:
            out[name] = MODELS[name](torch, device, half, repeats, sync)
        except (ImportError, SamUnavailable, HandModelUnavailable) as e:
            out[name] = {"skipped": f"does not run here: {e}"}
    return out
