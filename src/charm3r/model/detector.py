"""GUP Net-style monocular 3D detector with the CHARM3R ground-depth fusion.

Forward (training): images ``(B, 3, H, W)``, per-image intrinsics ``K (B, 3, 3)`` and camera heights
``cam_height_m (B,)`` of the *input* images (after augmentation), and the ROIs with their classes:
GUP's, the 2D boxes the dense heads predict at the GT heatmap centres (``roi_cells``), or given
boxes ``(N, 5)`` (e.g. the GT boxes, ``train.rois: gt``). Returns the dense maps and, per ROI, the 3D
outputs with the regressed, ground and fused depths. Everything is in input-image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from ..data.kitti import DETECTION_CLASSES
from ..errors import GeometryError, NonFiniteError, check_choice
from ..geometry import plucker_rays
from .backbone import StrideFourNeck, build_backbone
from .decode import decode_heading, decode_peaks, predicted_rois
from .ground import ALPHA_MODES, DEPTH_MODES, bottom_centre_v, depth_mode, ground_depth
from .heads import DenseHeads, RoiHead

CLASS_NAMES = DETECTION_CLASSES
# class mean sizes (h, w, l), metres: the authors' CARLA data (SPEC section 4)
MEAN_SIZES_HWL = ((1.8032, 2.1036, 4.8104), (1.7431, 0.8494, 0.9110), (1.7336, 0.8230, 1.7530))


@dataclass(frozen=True)
class DetectorConfig:
    """Model settings. ``depth_mode``: regress | charm3r | charm3r_official | learned | ground.

    ``ground_stop_grad``: the depth loss reaches the ground branch through alpha only, not through the
    projected 3D centre ``v_c`` (which keeps its own offset loss). Without it the fused depth loss
    pulls ``v_c`` to wherever the ground depth fits before alpha learns anything (alpha's gradient
    is zero while ``v_c = v_c2d``), and the boxes' y comes out biased (measured: 0.3-0.4 m on an
    overfitted model); README "Design notes".

    ``ses_scales``: the scales of an SES backbone (``backbone: NAME_ses``, DEVIANT); DEVIANT's CARLA
    configs use (0.83, 1.0), its KITTI config (0.83, 0.9, 1.0). ``ses_init``: with
    ``backbone_weights``, ``projected`` fits the pretrained ``k x k`` kernels in the SES basis at the
    smallest scale (DEVIANT's start from ImageNet); ``random`` starts them from a He initialisation,
    so that only the ``1 x 1`` convolutions and the norms are pretrained (the toolkit's behaviour
    before 18 December 2026).

    ``backbone_weights``: ``imagenet`` (the packaged ImageNet weights of ``tf_efficientnet_lite0/1/2``)
    or a local state-dict file; None trains from scratch.

    ``alpha_init``: ``labels``: training starts alpha at each class's median of the alpha that puts
    ``v_b`` on the projected GT bottom centre of the training labels (the ``alpha_prior`` buffer,
    computed by ``charm3r.train``; the head learns the residual); ``zero``: alpha starts at 0.

    ``alpha_grad``: what trains alpha. ``depth`` (the paper): the fused depth loss, through the
    ground depth. ``bottom`` (ours): only the bottom-centre L1 term (``loss.bottom_weight``), which
    then reaches alpha alone (the 2D box and ``v_c`` are detached in it); the fused depth loss still
    trains the 2D box through the ground depth but not alpha. Inside the average the fused loss
    cannot tell a long regressed branch from a short ground branch; this anchors the ground branch
    on the geometry. The outputs are the same function of the weights either way.

    ``ground_box_grad``: the depth loss reaches the predicted 2D box (its centre row and height)
    through the ground depth too (the paper's graph). Off, the box learns from its own losses and
    ``z_geo`` only, as in Source; with ``alpha_grad: bottom`` the ground branch then learns from
    the bottom-centre term alone (measured: with it on, the fused loss bends the boxes to fit the
    ground depth and AP2D falls).

    ``geo_box_grad``: the depth loss reaches the predicted 2D box's height through the geometric
    depth ``z_geo = f h3d / h2d`` and its log-variance (GUP Net's graph, the default). Off (ours),
    ``h2d`` is detached there and the 2D box learns from its own losses alone. In a fused model the
    regressed branch is trained toward ``2 z - z_ground``, so with the box in ``z_geo``'s graph the
    ground branch's errors on the training frames reach the 2D box's height, which the ground
    branch reads its row from (measured: the boxes grow at -27 in; README, the humps study).

    ``ground_logvar``: what the ground branch's log-variance head (alpha's, SPEC) predicts. ``depth``:
    the ground depth's log-variance itself. Its output unit starts at zero as the residual depth's
    does and, in the ``charm3r`` average, gets the same gradient, so the two stay equal through any
    training (measured: equal to 1.4e-7 in every fused model checked; README) and the ground branch
    never learns an uncertainty of its own. ``row`` (ours): the bottom-centre row's log-variance
    (px^2), carried to depth by the delta method as GUP carries the 3D height's through ``z_geo``:
    ``dz/dv = z^2 / (f H)`` on the level ground, so a pixel weighs more for a far object and a low
    camera.

    ``ground_pitch`` (beyond the paper): the ground depth uses each camera's pitch (the calib's
    ``gd_to_cam`` rotation; SPEC section 3's pitch form) in training, testing and prediction; off,
    every camera is taken as level (Lemma 2, the paper's). The forward passes take the pitch as
    ``cam_pitch_rad``; this flag says whether the toolkit gives it.

    ``roi_rays`` (beyond the paper): the camera-ray coordinates appended to the ROI features. ``uv``
    (GUP Net's coordinate maps, as camera rays): both; ``u``: the horizontal one alone, so the ROI
    head does not read an object's image row, the cue that ties a depth learned at one camera
    height to that height (``(v_b - c_y) / f_y = H / z`` on the ground).
    """

    backbone: str = "regnetx_002"
    backbone_weights: str | None = None
    neck_channels: int = 64
    depth_mode: str = "charm3r"
    alpha_mode: str = "product"
    ground_relu: bool = True
    far_depth_m: float = 200.0
    plucker: bool = False
    ground_stop_grad: bool = True
    ses_scales: tuple[float, ...] = (0.83, 1.0)
    ses_init: str = "projected"
    alpha_init: str = "labels"
    alpha_grad: str = "depth"
    ground_box_grad: bool = True
    geo_box_grad: bool = True
    ground_logvar: str = "depth"
    ground_pitch: bool = False
    roi_rays: str = "uv"

    def __post_init__(self):
        check_choice("roi_rays", self.roi_rays, ("uv", "u"))
        check_choice("ground_logvar", self.ground_logvar, ("depth", "row"))
        check_choice("ses_init", self.ses_init, ("projected", "random"))
        check_choice("alpha_grad", self.alpha_grad, ("depth", "bottom"))
        check_choice("alpha_init", self.alpha_init, ("labels", "zero"))
        check_choice("depth_mode", self.depth_mode, DEPTH_MODES)
        check_choice("alpha_mode", self.alpha_mode, ALPHA_MODES)


@dataclass
class RoiOutputs:
    """The ROI head's outputs for ``N`` ROIs. Pixels are the network input's; depths and sizes are
    metres in the camera's frame (x right, y down, z forward); log-variances are of metres^2."""

    box2d: torch.Tensor  # (N, 4) the ROI, x1 y1 x2 y2 px
    offset3d: torch.Tensor  # (N, 2) projected 3D centre minus the ROI's centre, over its width and height
    size3d: torch.Tensor  # (N, 3) h, w, l residual to the class mean size, m
    dims_hwl: torch.Tensor  # (N, 3) h, w, l, m
    heading: torch.Tensor  # (N, 24) 12 bin logits then 12 in-bin residuals (rad)
    u_c: torch.Tensor  # (N,) projected 3D centre, column px
    v_c: torch.Tensor  # (N,) projected 3D centre, row px
    alpha: torch.Tensor  # (N,) CHARM3R's alpha (eq. 4), the class prior included
    v_b: torch.Tensor  # (N,) bottom-centre row px the ground depth is read at
    v_b_loss: torch.Tensor  # (N,) the same row, in the graph the bottom-centre loss uses (model.alpha_grad)
    z_geo: torch.Tensor  # (N,) f h3d / h2d, m
    z_reg: torch.Tensor  # (N,) z_geo + the regressed residual, m
    z_ground: torch.Tensor  # (N,) the ground branch's depth (Lemma 2 at v_b, each image's camera height), m
    z: torch.Tensor  # (N,) the depth mode's depth, m
    z_logvar: torch.Tensor  # (N,) log-variance of z
    h_logvar: torch.Tensor  # (N,) log-variance of the 3D height
    lv_reg: torch.Tensor  # (N,) log-variance of z_reg
    lv_ground: torch.Tensor  # (N,) log-variance of z_ground

    def tensors(self) -> list[torch.Tensor]:
        return [getattr(self, f.name) for f in fields(self)]


@dataclass
class DetectorOutputs:
    """:meth:`Detector.forward`'s outputs: the dense maps at stride 4 and the ROI outputs."""

    heatmap: torch.Tensor  # (B, 3, H/4, W/4) class heatmap logits (Car, Pedestrian, Cyclist)
    offset2d: torch.Tensor  # (B, 2, H/4, W/4) 2D centre's sub-cell offset, cells
    size2d: torch.Tensor  # (B, 2, H/4, W/4) log of the 2D box width and height in cells
    rois: RoiOutputs


def check_cameras(images: torch.Tensor, K: torch.Tensor, cam_height_m: torch.Tensor) -> None:
    """A :class:`GeometryError` unless ``K`` is ``(B, 3, 3)`` with finite entries and focal lengths
    > 0 and ``cam_height_m`` is ``(B,)``, finite and > 0, for the ``B`` images of ``images``
    (kornia's ``KORNIA_CHECK_SHAPE`` in spirit: the error names the tensor and the shape)."""
    B = images.shape[0]
    if tuple(K.shape) != (B, 3, 3):
        raise GeometryError(f"K must be (B, 3, 3) with B = {B} images, got {tuple(K.shape)}")
    if tuple(cam_height_m.shape) != (B,):
        raise GeometryError(f"cam_height_m must be (B,) with B = {B} images, got {tuple(cam_height_m.shape)}")
    if not bool(torch.isfinite(K).all()) or not bool((K[:, 0, 0] > 0).all() and (K[:, 1, 1] > 0).all()):
        raise GeometryError("K must be finite with focal lengths > 0")
    if not bool(torch.isfinite(cam_height_m).all() and (cam_height_m > 0).all()):
        raise GeometryError(f"cam_height_m must be finite and > 0 metres, got {cam_height_m.tolist()}")


def _float_or_none(t):
    return None if t is None else t.float()


def _exporting() -> bool:
    """Whether the model is being traced into a graph (``charm3r export``)."""
    return torch.compiler.is_exporting() or torch.onnx.is_in_onnx_export()


# what detect_dense returns, in this order (the outputs of the exported ONNX graph)
DETECTION_KEYS = ("cls", "score", "box2d", "uv_c", "z", "dims_hwl", "alpha", "z_reg", "z_ground", "v_b", "score2d")


def split_detections(dense: dict, score_threshold: float) -> list[dict]:
    """``(B, k, ...)`` detections (:meth:`Detector.detect_dense`, or the ONNX graph's outputs as
    tensors) to one dict per image of those with ``score > score_threshold``."""
    keep = dense["score"] > score_threshold
    return [{key: dense[key][b][keep[b]] for key in DETECTION_KEYS} for b in range(keep.shape[0])]


class Detector(nn.Module):
    """GUP Net's monocular 3D detector, with CHARM3R's ground branch and depth fusions.

    A timm backbone and a stride-4 neck feed dense heads (class heatmap, 2D centre offset, 2D size);
    an ROI head on each 2D box gives the 3D centre offset, 3D size, heading, depth residual, alpha and
    their log-variances. The depth is made by the configured depth mode
    (:data:`~charm3r.model.ground.DEPTH_MODE_TABLE`) from ``z_geo = f h3d / h2d``, the residual and
    the ground depth at the bottom centre (Lemma 2 with each image's own camera height).

    Entry points, all with the images first and the cameras last: :meth:`forward` (training),
    :meth:`detect` (inference), :meth:`heads_on` (the ROI outputs on given boxes). Pixels are those
    of the network input, depths metres in the camera's frame.
    """

    def __init__(self, *, config: DetectorConfig, load_backbone_weights: bool = True):
        """``load_backbone_weights=False`` skips ``config.backbone_weights`` (a checkpoint about to be
        loaded holds the trained backbone)."""
        super().__init__()
        self.config = config
        in_chans = 3 + (6 if config.plucker else 0)
        self.backbone = build_backbone(config.backbone, in_chans=in_chans, ses_scales=config.ses_scales,
                                       ses_init=config.ses_init,
                                       weights_path=config.backbone_weights if load_backbone_weights else None)
        info = self.backbone.feature_info
        self.neck = StrideFourNeck(in_channels=info.channels(), reductions=info.reduction(),
                                   out_channels=config.neck_channels)
        self.dense = DenseHeads(channels=config.neck_channels, num_classes=len(CLASS_NAMES))
        self.roi = RoiHead(channels=config.neck_channels, num_classes=len(CLASS_NAMES), rays=config.roi_rays)
        self.register_buffer("mean_sizes", torch.tensor(MEAN_SIZES_HWL), persistent=False)
        # per-class start of alpha (set from the training labels; saved with the model)
        self.register_buffer("alpha_prior", torch.zeros(len(CLASS_NAMES)))
        # NHWC convolutions: faster with oneDNN on CPUs (benchmarks/speed.py) and the layout tensor cores want
        self.backbone.to(memory_format=torch.channels_last)
        self.neck.to(memory_format=torch.channels_last)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints from before alpha_prior existed trained with alpha starting at 0
        state_dict.setdefault(prefix + "alpha_prior", torch.zeros_like(self.alpha_prior))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward_features(self, images: torch.Tensor, K: torch.Tensor, cam_height_m: torch.Tensor) -> torch.Tensor:
        """``(B, C, H/4, W/4)`` stride-4 features; with ``plucker`` the 6 ray channels are appended
        to the RGB input first (SPEC section 5). Every entry point comes through here, so the
        cameras are checked here: ``K (B, 3, 3)`` finite with focal lengths > 0, ``cam_height_m (B,)``
        finite and > 0 (metres), ``B`` the images' batch."""
        if not _exporting():  # data-dependent checks: a traced graph has none
            check_cameras(images, K, cam_height_m)
        if self.config.plucker:
            rays = plucker_rays(K.to(images.dtype), cam_height_m.to(images.dtype), images.shape[-2:])
            images = torch.cat([images, rays], dim=1)
        return self.neck(self.backbone(images.contiguous(memory_format=torch.channels_last)))

    @staticmethod
    def _float32(feat: torch.Tensor):
        """The heads run in float32 even inside an autocast region: a bfloat16 output carries 8
        mantissa bits, 0.2 m at 50 m of depth, more than the depth errors this toolkit measures."""
        return torch.autocast(device_type=feat.device.type, enabled=False)

    def forward_head(self, feat, boxes, cls_idx, K, cam_height_m, cam_pitch_rad=None) -> RoiOutputs:
        """Per-ROI 3D outputs. ``boxes (N, 5)`` = (batch, x1, y1, x2, y2) px; ``cls_idx (N,)``;
        ``cam_pitch_rad (B,)``: with it the ground depth takes each camera's pitch (the pitch form),
        without it the camera is level (Lemma 2)."""
        cfg = self.config
        if not _exporting() and not bool(torch.isfinite(boxes).all()):  # roi_align crashes the process on NaN boxes
            raise NonFiniteError(f"{int((~torch.isfinite(boxes)).any(1).sum())} of {len(boxes)} ROI boxes are "
                                 "NaN or inf: the weights have diverged")
        onehot = nn.functional.one_hot(cls_idx, len(CLASS_NAMES))
        out = self.roi(feat, boxes, K, onehot)
        b = boxes[:, 1:]
        w2d = (b[:, 2] - b[:, 0]).clamp(min=1.0)
        h2d = (b[:, 3] - b[:, 1]).clamp(min=1.0)
        cu, cv = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        Kb = K[boxes[:, 0].long()]
        fy, cy = Kb[:, 1, 1], Kb[:, 1, 2]
        roi_cam_height = cam_height_m[boxes[:, 0].long()]
        roi_pitch = None if cam_pitch_rad is None else cam_pitch_rad[boxes[:, 0].long()]
        u_c = cu + out["offset3d"][:, 0] * w2d
        v_c = cv + out["offset3d"][:, 1] * h2d
        dims = self.mean_sizes[cls_idx] + out["size3d"]
        h3d = dims[:, 0].clamp(min=0.1)
        h2d_geo = h2d if cfg.geo_box_grad else h2d.detach()
        z_geo = fy * h3d / h2d_geo
        z_res = 1.0 / torch.sigmoid(out["depth"][:, 0]) - 1.0
        # log-variance of z_geo from that of h (delta method), combined with the residual's (GUP)
        lv_geo = out["h_logvar"][:, 0] + 2 * torch.log(fy / h2d_geo)
        lv_reg = torch.logaddexp(lv_geo, out["depth_logvar"][:, 0])
        v_c_ground = v_c.detach() if cfg.ground_stop_grad else v_c
        alpha = out["alpha"][:, 0] + self.alpha_prior[cls_idx]
        cv_g, h2d_g = (cv, h2d) if cfg.ground_box_grad else (cv.detach(), h2d.detach())
        if cfg.alpha_grad == "bottom":
            v_b = bottom_centre_v(v_c_ground, cv_g, h2d_g, alpha.detach(), mode=cfg.alpha_mode)
            v_b_loss = bottom_centre_v(v_c.detach(), cv.detach(), h2d.detach(), alpha, mode=cfg.alpha_mode)
        else:
            v_b = bottom_centre_v(v_c_ground, cv_g, h2d_g, alpha, mode=cfg.alpha_mode)
            v_b_loss = v_b if cfg.ground_box_grad else bottom_centre_v(v_c_ground, cv, h2d, alpha, mode=cfg.alpha_mode)
        z_ground = ground_depth(v_b, fy, cy, roi_cam_height, relu=cfg.ground_relu, far_depth_m=cfg.far_depth_m,
                                pitch_rad=roi_pitch)
        mode = depth_mode(cfg.depth_mode)
        lv_ground = out["alpha_logvar"][:, 0]
        if cfg.ground_logvar == "row":  # var(z) = (z^2 / (f H))^2 var(v_b); |z|: no ReLU may make it negative
            lv_ground = lv_ground + 4 * torch.log(z_ground.abs().clamp(min=1e-3)) - 2 * torch.log(fy * roi_cam_height)
        z = mode.depth(z_geo, z_res, z_ground, torch.sigmoid(out["lam"][:, 0]), lv_reg, lv_ground)
        lv = mode.logvar(lv_geo, out["depth_logvar"][:, 0], lv_reg, lv_ground)
        return RoiOutputs(box2d=b, offset3d=out["offset3d"], size3d=out["size3d"], dims_hwl=dims, heading=out["heading"],
                          u_c=u_c, v_c=v_c, alpha=alpha, v_b=v_b, v_b_loss=v_b_loss, z_geo=z_geo, z_reg=z_geo + z_res,
                          z_ground=z_ground, z=z, z_logvar=lv, h_logvar=out["h_logvar"][:, 0], lv_reg=lv_reg,
                          lv_ground=lv_ground)

    def forward(self, images, boxes, cls_idx, K, cam_height_m, *, roi_cells=None, cam_pitch_rad=None) -> DetectorOutputs:
        """Dense maps and per-ROI outputs (:class:`DetectorOutputs`). ``images (B, 3, H, W)``,
        ``cls_idx (N,)``, ``K (B, 3, 3)``, ``cam_height_m (B,)`` metres. ``roi_cells (N, 2)`` =
        (batch, flat stride-4 cell): the ROIs are the boxes the dense heads predict there (GUP's
        training ROIs; ``boxes`` is then unused); otherwise ``boxes (N, 5)`` =
        (batch, x1, y1, x2, y2) px are the ROIs."""
        feat = self.forward_features(images, K, cam_height_m)
        with self._float32(feat):
            feat = feat.float()
            out = self.dense(feat)
            if roi_cells is not None:
                h_img, w_img = images.shape[-2:]
                boxes = predicted_rois(out["offset2d"], out["size2d"], roi_cells[:, 0], roi_cells[:, 1],
                                       stride=self.roi.stride, image_wh=(w_img, h_img))
            rois = self.forward_head(feat, boxes.float(), cls_idx, K.float(), cam_height_m.float(),
                                     _float_or_none(cam_pitch_rad))
        return DetectorOutputs(heatmap=out["heatmap"], offset2d=out["offset2d"], size2d=out["size2d"], rois=rois)

    @torch.no_grad()
    def heads_on(self, images, rois, cls_idx, K, cam_height_m, *, cam_pitch_rad=None) -> RoiOutputs:
        """This model's ROI outputs on given ROIs ``(N, 5)`` (e.g. another model's detections); the
        arguments in :meth:`forward`'s order."""
        feat = self.forward_features(images, K, cam_height_m)
        with self._float32(feat):
            return self.forward_head(feat.float(), rois.float(), cls_idx, K.float(), cam_height_m.float(),
                                     _float_or_none(cam_pitch_rad))

    @torch.no_grad()
    def detect_dense(self, images, K, cam_height_m, *, topk: int = 50, cam_pitch_rad=None) -> dict:
        """Every image's ``topk`` peaks, as ``(B, topk, ...)`` tensors with the keys of
        :data:`DETECTION_KEYS` (no score threshold: fixed shapes, the graph ``charm3r export`` writes).

        Peaks of the heatmap (3x3 max-pool, top-``topk``) give 2D boxes and classes; the ROI head gives
        the 3D outputs. ``score = heatmap score x exp(-sigma)``, sigma the depth's standard deviation;
        ``score2d`` is the heatmap score alone (the 2D box's confidence).
        """
        feat = self.forward_features(images, K, cam_height_m)
        with self._float32(feat):
            feat = feat.float()
            dense = self.dense(feat)
            h_img, w_img = images.shape[-2:]
            heat, cls, boxes = decode_peaks(dense["heatmap"], dense["offset2d"], dense["size2d"],
                                            topk=topk, stride=self.roi.stride, image_wh=(w_img, h_img))
            B, k = heat.shape
            batch = torch.arange(B, device=images.device).repeat_interleave(k).to(boxes.dtype)
            rois = torch.cat([batch[:, None], boxes.reshape(-1, 4)], dim=1)
            r = self.forward_head(feat, rois, cls.reshape(-1), K.float(), cam_height_m.float(),
                                  _float_or_none(cam_pitch_rad))
            sigma = torch.exp(0.5 * r.z_logvar)
            score = heat.reshape(-1) * torch.exp(-sigma)
            alpha = decode_heading(r.heading)
        per = {"cls": cls.reshape(-1), "score": score, "box2d": boxes.reshape(-1, 4),
               "uv_c": torch.stack([r.u_c, r.v_c], 1), "z": r.z, "dims_hwl": r.dims_hwl, "alpha": alpha,
               "z_reg": r.z_reg, "z_ground": r.z_ground, "v_b": r.v_b, "score2d": heat.reshape(-1)}
        return {key: per[key].reshape(B, k, *per[key].shape[1:]) for key in DETECTION_KEYS}

    @torch.no_grad()
    def detect(self, images, K, cam_height_m, *, topk: int = 50, score_threshold: float = 0.0,
               cam_pitch_rad=None) -> list[dict]:
        """Detections of each image, in input-image pixels and camera-frame metres: per image
        ``{"cls", "score", "box2d" (k, 4), "uv_c" (k, 2), "z", "dims_hwl" (k, 3), "alpha", "z_reg",
        "z_ground", "v_b", "score2d"}`` tensors (``v_b``: the bottom centre's row, the ground branch's
        pixel; ``score2d``: the heatmap score) of
        the :meth:`detect_dense` peaks kept where ``score > score_threshold``.
        """
        return split_detections(self.detect_dense(images, K, cam_height_m, topk=topk, cam_pitch_rad=cam_pitch_rad),
                                score_threshold)
