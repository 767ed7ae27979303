"""LaneATT (Tabelini et al., "Keep your Eyes on the Lane", CVPR 2021) in plain PyTorch, CPU-ready.

ResNet backbone cut at stride 32 -> 1x1 reduction -> anchor-based feature pooling (each anchor
takes the feature column it crosses at every feature row) -> attention over the other anchors
(global feature) -> [global, local] -> classification (2 logits) and regression heads.
The regression head gives, per anchor, a start-row correction, the length (rows) and 72 x offsets
(pixels) added to the anchor line. Training: softmax focal loss (alpha 0.25, gamma 2) over
positive and negative anchors + smooth L1 on start, length and offsets of the positives (all in
pixels), total ``10 * cls + reg`` (LaneATT Sec. 3.3; LaneATT regresses the length in rows and
takes the start from the anchor; here the start is regressed too so lanes may begin anywhere). Decoding: confidence threshold, then :func:`lane_nms`.

Input: a (B, 2, H, W) tensor: channel 0 the intensity image in [0, 1], channel 1 the depth in
metres divided by :data:`DEPTH_SCALE` and clipped to [0, 1] (see :func:`encode_input`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from apps.lanes.anchors import AnchorSet, cut_indices, decode_points, generate_anchors
from apps.lanes.nms import lane_nms

DEPTH_SCALE = 40.0  # metres mapped to 1.0 in the depth input channel


def encode_input(intensity: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(2, H, W) float32 network input from a view's intensity [0, 1] and depth (m) images."""
    inten = np.clip(np.nan_to_num(np.asarray(intensity, np.float32)), 0.0, 1.0)
    dep = np.clip(np.nan_to_num(np.asarray(depth, np.float32)) / DEPTH_SCALE, 0.0, 1.0)
    return np.stack([inten, dep]).astype(np.float32)


@dataclass
class LaneATTConfig:
    img_h: int = 240
    img_w: int = 480
    backbone: str = "resnet34"        # resnet34 | resnet18
    in_channels: int = 2
    n_offsets: int = 72
    anchor_feat_channels: int = 64
    n_side_origins: int = 72
    n_bottom_origins: int = 128
    topk_anchors: int = 1000          # anchors kept (most matched on the training labels)
    max_lanes: int = 4
    # thresholds in pixels for a 640-wide image (LaneATT's TuSimple settings); scaled by img_w / 640
    t_pos: float = 15.0
    t_neg: float = 20.0
    nms_thres: float = 45.0
    conf_threshold: float = 0.2
    pre_nms_topk: int = 200
    cls_weight: float = 10.0
    extra: dict = field(default_factory=dict)

    @property
    def px_scale(self) -> float:
        return self.img_w / 640.0

    @property
    def strip_px(self) -> float:
        """Pixel rows between two of the ``n_offsets`` lane rows (strips): start and length are
        regressed in strips."""
        return (self.img_h - 1) / (self.n_offsets - 1)


def _backbone(name: str, in_channels: int) -> tuple[nn.Module, int]:
    import torchvision

    if name not in ("resnet18", "resnet34"):
        raise ValueError(f"unknown backbone {name!r}; choose resnet18 or resnet34")
    net = getattr(torchvision.models, name)(weights=None)  # random init: no weight download
    if in_channels != 3:
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
    return nn.Sequential(*list(net.children())[:-2]), 512


def _feature_size(n: int) -> int:
    """Output size of a torchvision ResNet (stride 32) for an input of size n."""
    n = (n + 2 * 3 - 7) // 2 + 1      # conv1
    n = (n + 2 * 1 - 3) // 2 + 1      # maxpool
    for _ in range(3):                # layer2..4 (stride-2 3x3 conv, padding 1)
        n = (n + 2 * 1 - 3) // 2 + 1
    return n


def proposal_rows(start: torch.Tensor, length: torch.Tensor, xs: torch.Tensor, img_w: int) -> torch.Tensor:
    """Lane rows of proposals: x at rows ``start <= k <= start + length`` (continuous row
    indices; ``length`` is end minus start) inside the image ``0 <= x <= W - 1``; NaN elsewhere."""
    S = xs.shape[-1]
    k = torch.arange(S, device=xs.device, dtype=xs.dtype)
    s = start[..., None] - 1e-3
    e = (start + length)[..., None] + 1e-3
    ok = (k >= s) & (k <= e) & (xs >= 0) & (xs <= img_w - 1)
    return torch.where(ok, xs, torch.full_like(xs, float("nan")))


def _insert_zero_diagonal(att: torch.Tensor) -> torch.Tensor:
    """(B, N, N-1) weights over the *other* anchors -> (B, N, N) with a zero diagonal.

    Row-major, the off-diagonal entries come in N-1 runs of N between consecutive diagonal
    slots, so pad each run with one zero and prepend one zero.
    """
    B, N = att.shape[:2]
    runs = F.pad(att.reshape(B, N - 1, N), (0, 1))
    return F.pad(runs.reshape(B, -1), (1, 0)).reshape(B, N, N)


class LaneATT(nn.Module):
    def __init__(self, cfg: LaneATTConfig | None = None, anchor_ids: np.ndarray | None = None):
        super().__init__()
        self.cfg = cfg = cfg or LaneATTConfig()
        self.backbone, ch = _backbone(cfg.backbone, cfg.in_channels)
        self.conv1 = nn.Conv2d(ch, cfg.anchor_feat_channels, kernel_size=1)
        self.fmap_h, self.fmap_w = _feature_size(cfg.img_h), _feature_size(cfg.img_w)
        self.all_anchors = generate_anchors(cfg.img_h, cfg.img_w, cfg.n_offsets,
                                            cfg.n_side_origins, cfg.n_bottom_origins)
        n = min(cfg.topk_anchors, len(self.all_anchors))
        self.n_anchors = n
        feat = cfg.anchor_feat_channels * self.fmap_h
        self.attention = nn.Linear(feat, n - 1)
        self.cls_layer = nn.Linear(2 * feat, 2)
        self.reg_layer = nn.Linear(2 * feat, 2 + cfg.n_offsets)  # d_start, length, offsets
        for layer in (self.attention, self.cls_layer, self.reg_layer):
            nn.init.normal_(layer.weight, 0.0, 0.001)
            nn.init.zeros_(layer.bias)
        self.register_buffer("anchor_ids", torch.zeros(n, dtype=torch.long))
        self.register_buffer("anchor_xs", torch.zeros(n, cfg.n_offsets))
        self.register_buffer("anchor_start", torch.zeros(n))
        self.register_buffer("cut_index", torch.zeros(n, self.fmap_h, dtype=torch.long), persistent=False)
        self.register_buffer("cut_valid", torch.zeros(n, self.fmap_h), persistent=False)
        if anchor_ids is None:  # evenly spread over all anchors until fitted to the labels
            anchor_ids = np.round(np.linspace(0, len(self.all_anchors) - 1, n)).astype(np.int64)
        self.set_anchors(anchor_ids)

    # -- anchors ---------------------------------------------------------------------------
    def set_anchors(self, ids: np.ndarray) -> None:
        """Use the anchors ``ids`` (indices into :attr:`all_anchors`, exactly ``n_anchors``)."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.shape != (self.n_anchors,):
            raise ValueError(f"need {self.n_anchors} anchor ids, got {ids.shape}")
        a = self.all_anchors.subset(ids)
        idx, valid = cut_indices(a, self.fmap_h, self.fmap_w)
        dev = self.anchor_xs.device
        self.anchor_ids.copy_(torch.from_numpy(ids).to(dev))
        self.anchor_xs.copy_(torch.from_numpy(a.xs).to(dev))
        self.anchor_start.copy_(torch.from_numpy(a.start.astype(np.float32)).to(dev))
        self.cut_index.copy_(torch.from_numpy(idx).to(dev))
        self.cut_valid.copy_(torch.from_numpy(valid.astype(np.float32)).to(dev))

    @property
    def anchors(self) -> AnchorSet:
        return self.all_anchors.subset(self.anchor_ids.cpu().numpy())

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        key = prefix + "anchor_ids"
        if key in state_dict:  # rebuild the non-persistent pooling indices
            self.set_anchors(state_dict[key].cpu().numpy())

    # -- forward ---------------------------------------------------------------------------
    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``x`` (B, C, H, W) -> ``logits`` (B, N, 2), ``start`` and ``length`` (B, N) in rows,
        ``xs`` (B, N, S) lane x in pixels (anchor + offset)."""
        f = self.conv1(self.backbone(x))                               # (B, C, Hf, Wf)
        B, C = f.shape[:2]
        local = f.flatten(2)[:, :, self.cut_index.reshape(-1)]          # (B, C, N*Hf)
        local = local.reshape(B, C, self.n_anchors, self.fmap_h) * self.cut_valid.to(f.dtype)
        local = local.permute(0, 2, 1, 3).reshape(B, self.n_anchors, C * self.fmap_h)
        att = torch.softmax(self.attention(local), dim=-1)             # (B, N, N-1)
        with torch.autocast(x.device.type, enabled=False):   # heads in fp32: x offsets in pixels
            heads = self._heads(_insert_zero_diagonal(att).float(), local.float())
        logits, reg = heads[..., :2], heads[..., 2:]
        start = self.anchor_start + reg[..., 0]
        return {"logits": logits.float(), "start": start.float(), "length": reg[..., 1].float(),
                "xs": (self.anchor_xs + reg[..., 2:]).float()}

    def _heads(self, att: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
        """Classification and regression outputs (B, N, 2 + 2 + S) of the anchors' features.

        LaneATT feeds ``[att @ local, local]`` to the linear heads. They are linear, so they
        commute with the attention's weighted sum: ``W_g (att @ local) = att @ (local W_g^T)``,
        and the (N x N) product runs on the heads' 76 outputs instead of the C * Hf = 512
        features (a sixth of the work; the same numbers up to rounding)."""
        w = torch.cat([self.cls_layer.weight, self.reg_layer.weight])   # (76, 2 * feat)
        b = torch.cat([self.cls_layer.bias, self.reg_layer.bias])
        feat = local.shape[-1]
        w_glob, w_local = w[:, :feat], w[:, feat:]
        return torch.bmm(att, local @ w_glob.T) + torch.nn.functional.linear(local, w_local, b)

    # -- decoding --------------------------------------------------------------------------
    @torch.no_grad()
    def decode(self, out: dict[str, torch.Tensor], conf_threshold: float | None = None,
               nms_thres: float | None = None, max_lanes: int | None = None) -> list[list[dict]]:
        """Per image, the detected lanes: ``{"xs": (S,) NaN-padded, "points": (K, 2) (x, y),
        "score": float}``, best first. NMS threshold in pixels of a 640-wide image (scaled)."""
        cfg = self.cfg
        conf = cfg.conf_threshold if conf_threshold is None else conf_threshold
        thr = (cfg.nms_thres if nms_thres is None else nms_thres) * cfg.px_scale
        top = cfg.max_lanes if max_lanes is None else max_lanes
        scores = torch.softmax(out["logits"], -1)[..., 1]
        lanes_xs = proposal_rows(out["start"], out["length"], out["xs"], cfg.img_w)
        result = []
        for b in range(scores.shape[0]):
            good = torch.nonzero((scores[b] >= conf) & (torch.isfinite(lanes_xs[b]).sum(-1) >= 2))[:, 0]
            if len(good) > cfg.pre_nms_topk:   # only the best candidates reach the NMS
                good = good[torch.topk(scores[b, good], cfg.pre_nms_topk).indices]
            keep = good[lane_nms(lanes_xs[b, good], scores[b, good], thr, top)] if len(good) else good
            lanes = []
            for i in keep.tolist():
                x = lanes_xs[b, i].cpu().numpy().astype(np.float64)
                s0 = float(out["start"][b, i])
                pts = decode_points(x, s0, s0 + float(out["length"][b, i]), cfg.img_h, cfg.img_w)
                lanes.append({"xs": x, "points": pts, "score": float(scores[b, i])})
            result.append(lanes)
        return result

    def fuse_for_inference(self) -> "LaneATT":
        """Fold every BatchNorm of the backbone into the convolution before it (eval only:
        the same outputs up to rounding, ~10 % less CPU). Returns self, in eval mode."""
        from torch.nn.utils.fusion import fuse_conv_bn_eval

        self.eval()
        stem = self.backbone
        if isinstance(stem[1], nn.BatchNorm2d):
            stem[0] = fuse_conv_bn_eval(stem[0], stem[1])
            stem[1] = nn.Identity()
        for layer in list(stem)[4:]:
            for block in layer:
                for c, b in (("conv1", "bn1"), ("conv2", "bn2")):
                    if isinstance(getattr(block, b), nn.BatchNorm2d):
                        setattr(block, c, fuse_conv_bn_eval(getattr(block, c), getattr(block, b)))
                        setattr(block, b, nn.Identity())
                ds = block.downsample
                if ds is not None and isinstance(ds[1], nn.BatchNorm2d):
                    ds[0] = fuse_conv_bn_eval(ds[0], ds[1])
                    ds[1] = nn.Identity()
        return self

    def config_dict(self) -> dict:
        return asdict(self.cfg)


# -- loss ------------------------------------------------------------------------------------
def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25,
               gamma: float = 2.0) -> torch.Tensor:
    """Softmax focal loss summed over anchors: ``-alpha (1 - p_t)^gamma log p_t`` (Lin et al.)."""
    logp = F.log_softmax(logits, dim=-1).gather(-1, target[..., None])[..., 0]
    p = logp.exp()
    return (-alpha * (1.0 - p) ** gamma * logp).sum()


def target_rows(targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Start row, length (end - start, rows) and presence of targets (T, S + 2) made by
    :func:`apps.lanes.anchors.lane_points_to_target`."""
    start, end = targets[:, -2], targets[:, -1]
    return start, end - start, torch.isfinite(start)


def anchor_distances(anchor_xs: torch.Tensor, target_xs: torch.Tensor) -> torch.Tensor:
    """(N, T) mean |x_anchor - x_lane| over each target lane's valid rows (LaneATT matching)."""
    m = torch.isfinite(target_xs)
    t = torch.where(m, target_xs, torch.zeros((), dtype=target_xs.dtype))
    return ((anchor_xs[:, None] - t[None]).abs() * m[None]).sum(-1) / m.sum(-1).clamp_min(1)[None]


def match_anchors(anchor_xs: torch.Tensor, target_xs: torch.Tensor, t_pos: float, t_neg: float):
    """LaneATT assignment: positive if the nearest lane is closer than ``t_pos`` px, negative
    if farther than ``t_neg``. Returns (positive (N,), negative (N,), nearest lane index (N,))."""
    N = anchor_xs.shape[0]
    if target_xs.shape[0] == 0:
        return (torch.zeros(N, dtype=torch.bool, device=anchor_xs.device),
                torch.ones(N, dtype=torch.bool, device=anchor_xs.device),
                torch.zeros(N, dtype=torch.long, device=anchor_xs.device))
    best, idx = anchor_distances(anchor_xs, target_xs).min(1)
    return best < t_pos, best > t_neg, idx


def laneatt_loss(model: LaneATT, out: dict[str, torch.Tensor], targets: torch.Tensor):
    """Focal classification + smooth-L1 regression loss, averaged over the batch.

    ``targets`` (B, L, S + 2): lane x per row (NaN where absent) and the continuous start and
    end rows (:func:`apps.lanes.anchors.lane_points_to_target`); padding lanes are all NaN.
    Returns (loss, {"cls": float, "reg": float, "positives": float}).
    """
    cfg = model.cfg
    t_pos, t_neg = cfg.t_pos * cfg.px_scale, cfg.t_neg * cfg.px_scale
    B = targets.shape[0]
    cls_total, reg_total, n_pos_total = 0.0, 0.0, 0
    for b in range(B):
        tb = targets[b][torch.isfinite(targets[b, :, -2])]
        tx = tb[:, :-2]
        pos, neg, idx = match_anchors(model.anchor_xs, tx, t_pos, t_neg)
        n_pos = int(pos.sum())
        n_pos_total += n_pos
        use = pos | neg
        cls = focal_loss(out["logits"][b][use], pos[use].long()) / max(n_pos, 1)
        if n_pos == 0:
            reg = out["xs"].new_zeros(())
        else:
            t_start, t_len, _ = target_rows(tb[idx[pos]])
            tgt = tx[idx[pos]]
            m = torch.isfinite(tgt)
            pred_x = out["xs"][b][pos]
            off = F.smooth_l1_loss(pred_x[m], tgt[m], reduction="sum") / m.sum()
            px = cfg.strip_px                               # pixels per row: ends to ~1 px
            se = F.smooth_l1_loss(out["start"][b][pos] * px, t_start * px) + \
                F.smooth_l1_loss(out["length"][b][pos] * px, t_len * px)
            reg = off + se
        cls_total = cls_total + cls
        reg_total = reg_total + reg
    cls_total, reg_total = cls_total / B, reg_total / B
    loss = cfg.cls_weight * cls_total + reg_total
    return loss, {"cls": float(torch.as_tensor(cls_total).detach()),
                  "reg": float(torch.as_tensor(reg_total).detach()), "positives": n_pos_total / B}


def anchor_frequency(anchors: AnchorSet, lanes_xs: list[np.ndarray], t_pos: float) -> np.ndarray:
    """How many training lanes each anchor matches (< t_pos px), for picking the top-k anchors
    (LaneATT's anchor filtering by frequency on the training set)."""
    freq = np.zeros(len(anchors), dtype=np.int64)
    ax = torch.from_numpy(anchors.xs.astype(np.float32))
    for xs in lanes_xs:
        t = torch.from_numpy(np.asarray(xs, dtype=np.float32).reshape(-1, ax.shape[1]))
        t = t[torch.isfinite(t).any(-1)]
        if len(t):
            freq += (anchor_distances(ax, t) < t_pos).sum(1).numpy()
    return freq


def topk_anchor_ids(freq: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` most frequent anchors (ties broken by index), sorted by index."""
    order = np.lexsort((np.arange(len(freq)), -freq))
    return np.sort(order[:k])


def build_model(backbone: str = "resnet34", img_h: int = 240, img_w: int = 480, **kw) -> LaneATT:
    return LaneATT(LaneATTConfig(backbone=backbone, img_h=img_h, img_w=img_w, **kw))


def save_checkpoint(path, model: LaneATT, **extra) -> None:
    """A lane-model checkpoint (:mod:`superlidar.checkpoint`): config, weights and ``extra``."""
    from superlidar.checkpoint import save_checkpoint as save

    save(path, "lanes", {"arch": "laneatt", "config": model.config_dict(),
                         "state_dict": model.state_dict(), **extra})


def load_checkpoint(path) -> tuple[LaneATT, dict]:
    """(model in eval mode, the checkpoint dict), read safely
    (:func:`superlidar.checkpoint.load_checkpoint`). Raises InputError on a bad file."""
    from superlidar.checkpoint import load_checkpoint as load
    from superlidar.errors import InputError

    ck = load(path, "lanes")
    cfg = LaneATTConfig(**ck["config"])
    model = LaneATT(cfg)
    try:
        model.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise InputError(f"lane weights {path} do not fit the model: {str(exc).splitlines()[0]}") from None
    return model.eval(), ck
