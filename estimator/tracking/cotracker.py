"""CoTracker3 online point tracking behind the `PointTracker` protocol (`tracking.backend=cotracker3`).

CoTracker3's online model (Karaev et al. 2024) tracks in windows of `window` = 16 frames that slide by
`step` = window / 2 = 8: call j sees frames [8j, 8j + 16), re-estimates the 8 frames it shares with
call j − 1 and adds 8 new ones. Its state (the queries' appearance features, the overlap's predictions)
belongs to one fixed query set: the queries (t, x, y) are declared when the state starts, and a query
on a frame the state has already passed cannot join it (its features are sampled only while its frame
is among a call's new frames). Our queries arrive on keyframes during the segment, on the frame just
fed, so they are always late.

Strategy — one online state per query group, plus one backward pass per group:
- The queries added between two chunks form a group. At the chunk that follows, the group gets its own
  online state (a shallow copy of the model: shared weights, own `online_*` buffers) whose windows lie
  on the same grid as every other state's, origin o = the last grid line at or before the group's first
  query frame, and at most `T − window` so its first window is complete now. Every later chunk advances
  every state by one call, so all tracks are updated together, every `step` frames, as with `lk`.
  This is CoTracker3 online tracking of each group exactly as if its queries had been declared at its
  state's start, not an approximation. The price: one window call per group and chunk; with queries on
  every other frame that is one new group per chunk, so chunk k costs k calls plus the new group's
  backward pass — quadratic in the segment's length. It is a GPU backend: on a CPU, one window call
  takes seconds.
- With `backward` set, each new group is also tracked backwards to the segment start: a fresh state is
  fed the segment's frame buffer in reverse, from the group's last query frame down to frame 0, with the
  queries declared at their reversed times (the network has no notion of time's direction; how well the
  trained weights track reversed motion is not measured here). The backward result fills each track's
  frames before its query frame; the forward state owns the query frame and after. One pass per new
  group, at the chunk that forms it, like `lk`'s `_backward` for its pending queries.
- The first chunk of a segment (frames 0..7) has no complete window yet: its state's origin is −8,
  and the window's first 8 frames are copies of frame 0 (the model's own padding repeats frames at the
  end; a static prefix is the same kind of padding at the front). Their predictions are dropped.
- `flush()` runs a last, partial call (step < T' < window frames; the model pads it) in every state; a
  flushed segment is final — `start()` before feeding the next one.

Output: pixels in the original frame size (the model sees frames resized to `interp_shape`, 384×512,
with align_corners, as `CoTrackerOnlinePredictor` does), NaN where a track has no estimate yet (frames
not covered by a call, or before its query frame without `backward`). `visible` = the model's
visibility × confidence (as the upstream predictor combines them) > `vis_thresh` (0.5; the upstream
predictor uses 0.6), inside the image and not on the `occluder` mask. A track's query frame holds the
query point itself, visible.

The `cotracker` package (not on PyPI) is imported lazily; weights load from `checkpoint` with
`torch.load(..., weights_only=True)`, so a checkpoint cannot run code when it is unpickled.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from estimator.checkpoints import load_weights, read_weights
from estimator.tracking.base import MotionPrior, TrackStore, TrackWindow

INSTALL_HINT = "pip install 'cotracker @ git+https://github.com/facebookresearch/co-tracker'"


class CoTrackerUnavailable(RuntimeError):
    """The cotracker3 backend cannot run here (package or checkpoint missing); the message says why."""


def _import_cotracker():
    try:
        import torch
        from cotracker.predictor import CoTrackerOnlinePredictor
    except ImportError as e:
        raise CoTrackerUnavailable(
            f"tracking.backend=cotracker3 needs the `cotracker` package (CoTracker3, not on PyPI): "
            f"{INSTALL_HINT} ({e}); or use tracking.backend=lk") from e
    return torch, CoTrackerOnlinePredictor


def load_checkpoint(model, path: str, device: str = "cpu") -> None:
    """Load CoTracker3 online weights (a state dict, or {"model": state dict}) into `model`, weights
    only. A file that is missing, not a checkpoint or not this model's weights raises
    CoTrackerUnavailable naming it."""
    key = "tracking.checkpoint"
    state = read_weights(path, key, CoTrackerUnavailable,
                         "the CoTracker3 online checkpoint (scaled_online.pth), or use tracking.backend=lk")
    load_weights(model, state, path, key, CoTrackerUnavailable, "the CoTracker3 online weights")
    model.to(device)


@dataclass
class _Group:
    """One query batch and its online state (a shallow model copy with its own online buffers)."""

    ids: np.ndarray  # (Q,) track ids
    qf: np.ndarray  # (Q,) local query frames
    qxy: np.ndarray  # (Q, 2) query points, original pixels
    origin: int  # local frame of the state's model-time 0 (may be < 0: front padding with frame 0)
    state: object
    queries: object  # (1, Q, 3) tensor (model time, x, y) at model resolution
    next_ind: int = 0  # model-time start of the next call
    closed: bool = False


class CoTrackerTracker(TrackStore):
    name = "cotracker3"

    def __init__(
        self,
        checkpoint: str = "",
        window: int = 16,
        step: int = 8,
        backward: bool = True,
        device: str = "auto",
        vis_thresh: float = 0.5,
        iters: int = 6,
        interp_shape: tuple[int, int] | None = None,
        random_weights: bool = False,
        model=None,
    ):
        """`checkpoint`: CoTracker3 online weights (.pth). `random_weights=True` (tests only) runs the
        untrained network when no checkpoint is given. `interp_shape` (H, W) overrides the model's input
        size (384×512, what the released weights were trained at; smaller only for tests). `model`: an
        already built online model (tests), instead of building one."""
        if step * 2 != window:
            raise ValueError(f"tracking: cotracker3 slides its window by half: step must be window/2, "
                             f"got window={window}, step={step}")
        self.window, self.step, self.backward = int(window), int(step), bool(backward)
        self.vis_thresh, self.iters = float(vis_thresh), int(iters)
        if model is None:
            self._torch, Predictor = _import_cotracker()
            if not checkpoint and not random_weights:
                raise CoTrackerUnavailable(
                    "tracking.backend=cotracker3 needs weights: set tracking.checkpoint to the CoTracker3 "
                    "online checkpoint (scaled_online.pth from huggingface.co/facebook/cotracker3); "
                    "or use tracking.backend=lk")
            model = Predictor(checkpoint=None, window_len=self.window).model
            if checkpoint:
                load_checkpoint(model, checkpoint, "cpu")
        else:
            import torch

            self._torch = torch
        from estimator.device import DeviceUnavailable, resolve_device

        try:
            self.device = str(resolve_device(device))  # `models.device`: auto | cpu | cuda[:N]
        except DeviceUnavailable as e:
            raise CoTrackerUnavailable(str(e)) from None
        self.model = model.to(self.device).eval()
        self.interp_shape = tuple(interp_shape or getattr(model, "model_resolution", (384, 512)))
        self.start()

    def set_motion_prior(self, prior: MotionPrior | None) -> None:
        """Ignored: CoTracker tracks the whole window at once and needs no camera-motion hint."""

    # -- state -----------------------------------------------------------------------------------
    def start(self) -> None:
        self._frames: list[int] = []
        self._img: list = []  # per frame: (Hi, Wi) float tensor on device, the model's input
        self._occ: list[np.ndarray | None] = []
        self._uv = np.full((0, 0, 2), np.nan, dtype=np.float32)
        self._vis = np.zeros((0, 0), dtype=bool)
        self._T = self._N = 0
        self._query_local: list[int] = []
        self._pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (local frame, ids, points)
        self._groups: list[_Group] = []
        self._since_chunk = 0
        self._known = 0  # frames [0, _known) have been through a forward call
        self._shape: tuple[int, int] | None = None
        self._flushed = False

    # -- resolution ------------------------------------------------------------------------------
    def _scale(self) -> np.ndarray:
        """Model pixels per original pixel in (x, y); align_corners maps pixel 0 → 0, W−1 → Wi−1."""
        H, W = self._shape
        Hi, Wi = self.interp_shape
        return np.array([(Wi - 1) / max(W - 1, 1), (Hi - 1) / max(H - 1, 1)], dtype=np.float64)

    def to_model(self, uv: np.ndarray) -> np.ndarray:
        return np.asarray(uv, dtype=np.float64) * self._scale()

    def from_model(self, uv: np.ndarray) -> np.ndarray:
        return np.asarray(uv, dtype=np.float64) / self._scale()

    # -- protocol --------------------------------------------------------------------------------
    def feed(self, frame_index: int, gray: np.ndarray,
             occluder: np.ndarray | None = None) -> TrackWindow | None:
        if self._flushed:
            raise RuntimeError("cotracker3: the segment was flushed; start() before feeding a new one")
        torch = self._torch
        if self._shape is None:
            self._shape = gray.shape[:2]
        elif gray.shape[:2] != self._shape:
            raise ValueError(f"frame {frame_index}: size {gray.shape[:2]} differs from the segment's "
                             f"{self._shape}")
        img = torch.from_numpy(np.ascontiguousarray(gray, dtype=np.float32)).to(self.device)[None, None]
        img = torch.nn.functional.interpolate(img, self.interp_shape, mode="bilinear", align_corners=True)
        self._img.append(img[0, 0])
        self._frames.append(int(frame_index))
        self._occ.append(None if occluder is None else np.asarray(occluder, dtype=bool))
        self._T += 1
        self._grow(self._T, self._N)
        self._since_chunk += 1
        if self._since_chunk >= self.step:
            return self._complete_chunk(final=False)
        return None

    def add_queries(self, frame_index: int, points: np.ndarray) -> np.ndarray:
        if len(points) == 0:
            return np.zeros(0, dtype=int)
        f, ids, pts = self._append_queries(frame_index, points)
        self._pending.append((f, ids, pts))
        return ids

    def flush(self) -> TrackWindow | None:
        if self._since_chunk == 0 and not self._pending:
            return None
        return self._complete_chunk(final=True)

    def latest(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        if self._known == 0:
            return None
        t = self._known - 1
        return self._frames[t], self._uv[t, : self._N], self._vis[t, : self._N]

    # -- chunks ----------------------------------------------------------------------------------
    def _complete_chunk(self, final: bool) -> TrackWindow:
        T = self._T
        new = self._new_group(T) if self._pending else None
        for g in self._groups:
            self._advance(g, T, final)
        if new is not None and self.backward and int(new.qf.max()) > 0:
            self._backward(new)
        self._since_chunk = 0
        self._flushed = final
        a = max(0, T - self.window)
        return TrackWindow(np.asarray(self._frames[a:]), self._uv[a:T, : self._N].copy(),
                           self._vis[a:T, : self._N].copy())

    def _new_group(self, T: int) -> _Group:
        torch = self._torch
        qf = np.concatenate([np.full(len(ids), f) for f, ids, _ in self._pending])
        ids = np.concatenate([ids for _, ids, _ in self._pending])
        qxy = np.concatenate([p for _, _, p in self._pending]).astype(np.float64)
        self._pending = []
        grid = self.step * (T // self.step)  # the last chunk boundary (T itself at a chunk)
        # On the chunk grid, with the first window complete now; before the first chunk (a flush of a
        # short segment) a single partial call from frame 0 does.
        origin = min(self.step * (int(qf.min()) // self.step), grid - self.window) if grid > 0 else 0
        q = np.concatenate([(qf - origin)[:, None], self.to_model(qxy)], axis=1)
        g = _Group(ids, qf, qxy, origin, self._fresh_state(),
                   torch.as_tensor(q, dtype=torch.float32, device=self.device)[None])
        self._groups.append(g)
        return g

    def _fresh_state(self):
        """Shared weights, own online buffers: `init_video_online_processing` assigns new ones on the
        copy, and the forward pass reassigns or updates only those."""
        state = copy.copy(self.model)
        state.init_video_online_processing()
        return state

    def _video(self, local: range):
        """(1, T', 3, Hi, Wi) model input for local frames (clamped to frame 0 before the segment)."""
        frames = [self._img[max(0, t)] for t in local]
        v = self._torch.stack(frames)[None, :, None]
        return v.expand(-1, -1, 3, -1, -1)

    def _call(self, state, queries, video, ind: int):
        """One online call at model time `ind`; returns coords (T', N, 2) model px and p_visible (T', N)."""
        with self._torch.no_grad():
            out = state(video=video, queries=queries, iters=self.iters, is_online=True)
        n = video.shape[1]
        coords = out[0][0, ind : ind + n].float().cpu().numpy()
        p = out[1][0, ind : ind + n]
        if len(out) > 3 and out[2] is not None:  # CoTracker3: visibility × confidence, as its predictor
            p = p * out[2][0, ind : ind + n]
        return coords, p.float().cpu().numpy()

    def _advance(self, g: _Group, T: int, final: bool) -> None:
        """Full window calls while the next window is complete; with `final`, a last partial one."""
        if g.closed:
            return
        while g.origin + g.next_ind + self.window <= T:
            self._run(g, self.window)
        start = g.origin + g.next_ind
        covered = start + (self.window - self.step if g.next_ind > 0 else 0)
        if final and T > covered:
            self._run(g, T - start)
            g.closed = True

    def _run(self, g: _Group, n: int) -> None:
        a = g.origin + g.next_ind
        coords, p = self._call(g.state, g.queries, self._video(range(a, a + n)), g.next_ind)
        g.next_ind += self.step
        t = np.arange(a, a + n)
        keep = t >= 0
        self._write(t[keep], g, coords[keep], p[keep], after_query=True)
        self._known = max(self._known, a + n)

    def _backward(self, g: _Group) -> None:
        """The group tracked from its last query frame back to frame 0 over the reversed buffer."""
        torch = self._torch
        f_max = int(g.qf.max())
        L = f_max + 1
        q = np.concatenate([(f_max - g.qf)[:, None], self.to_model(g.qxy)], axis=1)
        queries = torch.as_tensor(q, dtype=torch.float32, device=self.device)[None]
        state = self._fresh_state()
        ind = 0
        while True:
            n = min(self.window, L - ind)
            r = np.arange(ind, ind + n)  # reversed time; local frame f_max − r
            video = torch.stack([self._img[f_max - k] for k in r])[None, :, None].expand(-1, -1, 3, -1, -1)
            coords, p = self._call(state, queries, video, ind)
            self._write(f_max - r, g, coords, p, after_query=False)
            if ind + self.window >= L:
                break
            ind += self.step

    def _write(self, t: np.ndarray, g: _Group, coords: np.ndarray, p: np.ndarray, after_query: bool) -> None:
        """Store a call's estimates for local frames t: forward calls own each track's frames after its
        query frame, backward calls those before it; the query frame keeps the query point."""
        H, W = self._shape
        uv = self.from_model(coords.reshape(-1, 2)).reshape(coords.shape).astype(np.float32)
        vis = p > self.vis_thresh
        vis &= (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
        own = (t[:, None] > g.qf[None, :]) if after_query else (t[:, None] < g.qf[None, :])
        for k, tk in enumerate(t):
            cols = own[k]
            if not np.any(cols):
                continue
            u, v = uv[k, cols], vis[k, cols]
            occ = self._occ[tk]
            if occ is not None and np.any(v):
                iu = np.clip(np.rint(u[:, 0]).astype(int), 0, W - 1)
                iv = np.clip(np.rint(u[:, 1]).astype(int), 0, H - 1)
                v = v & ~occ[iv, iu]
            self._uv[tk, g.ids[cols]] = u
            self._vis[tk, g.ids[cols]] = v
