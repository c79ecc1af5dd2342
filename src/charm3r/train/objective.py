"""The training objective: GUP Net's loss terms and its hierarchical task learning (HTL) weights."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..model.losses import focal_loss, heading_loss, laplacian_aleatoric_loss

# each 3D task waits for the tasks it is computed from (GUP Net, sec. 3.3)
TASK_PARENTS = {"heatmap": (), "offset2d": (), "size2d": (),
                "offset3d": ("offset2d", "size2d"), "size3d": ("offset2d", "size2d"),
                "heading": ("offset2d", "size2d"), "depth": ("offset2d", "size2d", "size3d")}
TERMS = tuple(TASK_PARENTS)


def gather_rois(batch: dict, rois: str = "predicted"):
    """The batch's objects: GT 2D boxes as ``(N, 5)`` ROIs, their classes, the flat (image, slot)
    mask and, for ``rois="predicted"`` (``train.rois``), their ``(N, 2)`` (image, flat heatmap cell)
    pairs, where GUP reads its training ROIs (None for ``gt``: the GT boxes are the ROIs).

    A batch without objects gets one whole-image ROI of class 0 (every parameter stays in the graph;
    :func:`loss_terms` zeroes the ROI losses) and no cells."""
    mask = batch["mask"]
    b_idx = torch.arange(mask.shape[0], device=mask.device)[:, None].expand_as(mask)[mask]
    if b_idx.numel() == 0:
        H, W = batch["image"].shape[-2:]
        boxes = torch.tensor([[0.0, 0.0, 0.0, W - 1.0, H - 1.0]], device=mask.device)
        return boxes, torch.zeros(1, dtype=torch.long, device=mask.device), mask, None
    boxes = torch.cat([b_idx[:, None].to(batch["box2d"].dtype), batch["box2d"][mask]], dim=1)
    cells = torch.stack([b_idx, batch["index"][mask]], dim=1) if rois == "predicted" else None
    return boxes, batch["cls"][mask], mask, cells


def loss_options(loss_cfg, depth_mode: str) -> dict:
    """:func:`loss_terms`'s weights from a ``loss`` config section for a model of ``depth_mode``
    (the bottom-centre term needs a ground branch: ``regress`` models get none)."""
    return {"branch_weight": loss_cfg.branch_weight,
            "bottom_weight": loss_cfg.bottom_weight if depth_mode != "regress" else 0.0}


def _at(dense: torch.Tensor, index: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(B, C, h, w)`` map read at flat cell ``index (B, n)`` -> ``(N, C)`` for the masked slots."""
    B, C = dense.shape[:2]
    flat = dense.reshape(B, C, -1)
    vals = flat.gather(2, index[:, None, :].expand(-1, C, -1)).permute(0, 2, 1)
    return vals[mask]


def loss_terms(out: dict, batch: dict, *, stride: int = 4, branch_weight: float = 0.0,
               bottom_weight: float = 0.0) -> dict:
    """Per-task losses (scalars) of one batch. With ``branch_weight`` > 0 the regressed and the
    ground depth get their own Laplacian losses too (``charm3r_aux``), added to the depth term; with
    ``bottom_weight`` > 0 an L1 loss on the bottom-centre row ``v_b`` against the projected GT bottom
    centre, in units of the ROI's height (ours), joins it too (on ``v_b_loss``: the same row, through
    which only alpha learns when the model's ``alpha_grad`` is ``bottom``).

    The 3D-centre offset is learned relative to the ROI the heads saw (the predicted 2D box with
    GUP's ROIs), so ``u_c, v_c`` land on the projected GT 3D centre either way."""
    mask, index = batch["mask"], batch["index"]
    r = out.rois
    t = {"heatmap": focal_loss(out.heatmap.float(), batch["heatmap"])}
    if int(mask.sum()) == 0:
        zero = out.heatmap.sum() * 0 + sum(v.sum() * 0 for v in r.tensors())
        return t | {k: zero for k in TERMS[1:]}
    t["offset2d"] = F.l1_loss(_at(out.offset2d.float(), index, mask), batch["offset2d"][mask])
    size_cells = (batch["size2d"][mask] / stride).clamp(min=0.25)
    t["size2d"] = F.l1_loss(_at(out.size2d.float(), index, mask), torch.log(size_cells))
    roi = r.box2d.detach()
    roi_size = (roi[:, 2:] - roi[:, :2]).clamp(min=1.0)
    t["offset3d"] = F.l1_loss(r.offset3d, (batch["center3d"][mask] - (roi[:, :2] + roi[:, 2:]) / 2) / roi_size)
    dims_gt = batch["dims_hwl"][mask]
    t["size3d"] = (laplacian_aleatoric_loss(r.dims_hwl[:, 0], dims_gt[:, 0], r.h_logvar)
                   + F.l1_loss(r.dims_hwl[:, 1:], dims_gt[:, 1:]) * 2 / 3)
    t["heading"] = heading_loss(r.heading, batch["heading_bin"][mask], batch["heading_res"][mask])
    z_gt = batch["depth_m"][mask]
    depth = laplacian_aleatoric_loss(r.z, z_gt, r.z_logvar)
    if branch_weight > 0:
        depth = depth + branch_weight * (laplacian_aleatoric_loss(r.z_reg, z_gt, r.lv_reg)
                                         + laplacian_aleatoric_loss(r.z_ground, z_gt, r.lv_ground))
    if bottom_weight > 0:
        depth = depth + bottom_weight * F.l1_loss(r.v_b_loss / roi_size[:, 1], batch["bottom_v"][mask] / roi_size[:, 1])
    t["depth"] = depth
    return t


HTL_RULES = ("gup", "inverted")


class HierarchicalTaskWeights:
    """GUP Net's hierarchical task learning (its paper's eq. 11 and the authors'
    ``Hierarchical_Task_Learning``).

    After each epoch the mean training loss of every task is recorded; the last ``window`` epochs
    are kept. Once the window is full, a task's decrease ``mean_diff`` is the mean of its lag-2 loss
    decreases over the window (``l[i] - l[i + 2]``), ``init_diff`` the first such value, and its
    learning progress ``c = 1 - relu(mean_diff / init_diff)`` (near 0 while it falls as fast as at
    first, 1 once it is flat). A child task's weight is ``t ** (1 - prod(c_parents))`` with
    ``t = min((e - window) / (epochs - window), 1)`` for the epoch ``e`` about to be trained: it grows
    at least linearly in time and jumps to 1 as soon as its parents have converged. Before the window
    fills, child tasks weigh 0; tasks without parents always weigh 1.

    Edge cases the authors' code leaves to floating point: an ``init_diff`` of exactly 0 gives
    ``c = 0``; a weight above 1 (parents whose ``c`` are both negative) is clipped to 1.

    ``rule="inverted"``: the rule this toolkit used before (``prod(c) ** (1 - t)`` over the mean
    decrease per epoch, 0 while any parent still falls), kept for the ablation that measures it.
    """

    def __init__(self, *, total_epochs: int, window: int = 5, parents=TASK_PARENTS, rule: str = "gup"):
        if rule not in HTL_RULES:
            raise ValueError(f"HTL rule must be one of {HTL_RULES}, got {rule!r}")
        self.total, self.window, self.parents, self.rule = total_epochs, window, dict(parents), rule
        self.history: list[dict[str, float]] = []
        self.init_diff: dict[str, float] | None = None
        self.weights = {k: (1.0 if not p else 0.0) for k, p in self.parents.items()}

    def _diff(self) -> dict[str, float]:
        h = self.history
        if self.rule == "inverted":  # mean decrease per epoch over the window
            return {k: (h[0][k] - h[-1][k]) / (self.window - 1) for k in self.parents}
        return {k: sum(h[i][k] - h[i + 2][k] for i in range(len(h) - 2)) / (len(h) - 2) for k in self.parents}

    def _progress(self, diff: dict[str, float]) -> dict[str, float]:
        out = {}
        for k in self.parents:
            init = self.init_diff[k]
            if self.rule == "inverted":
                ratio = diff[k] / init if init > 0 else 0.0
                out[k] = 1.0 - min(max(ratio, 0.0), 1.0)
            else:
                out[k] = 1.0 - max(diff[k] / init, 0.0) if init != 0 else 0.0
        return out

    def end_epoch(self, epoch: int, mean_losses: dict[str, float]) -> dict[str, float]:
        """Record epoch ``epoch``'s (0-based) mean losses; returns the weights for the next epoch."""
        self.history = (self.history + [{k: float(mean_losses[k]) for k in self.parents}])[-self.window:]
        if len(self.history) < self.window:
            return dict(self.weights)
        diff = self._diff()
        if self.init_diff is None:
            self.init_diff = diff
        progress = self._progress(diff)
        t = min(max((epoch + 1 - self.window) / max(self.total - self.window, 1), 0.0), 1.0)
        for k, ps in self.parents.items():
            if not ps:
                continue
            c = math.prod(progress[p] for p in ps)
            if self.rule == "inverted":
                self.weights[k] = c ** (1.0 - t) if t < 1.0 else 1.0
            else:  # t <= 1 and an exponent > 0 keep it <= 1
                self.weights[k] = t ** (1.0 - c) if c < 1.0 else 1.0
        return dict(self.weights)

    def state_dict(self) -> dict:
        return {"rule": self.rule, "history": self.history, "init_diff": self.init_diff, "weights": self.weights}

    def load_state_dict(self, state: dict) -> None:
        if state.get("rule", "inverted") != self.rule:
            raise ValueError(f"task weights saved with HTL rule {state.get('rule', 'inverted')!r}, "
                             f"this run uses {self.rule!r}")
        self.history = [dict(h) for h in state["history"]]
        init = state.get("init_diff", state.get("first_rate"))
        self.init_diff = dict(init) if init is not None else None
        self.weights = dict(state["weights"])


class ConstantWeights:
    """Every task weighs 1 (``loss.htl: false``)."""

    def __init__(self):
        self.weights = {k: 1.0 for k in TASK_PARENTS}

    def end_epoch(self, epoch, mean_losses):
        return dict(self.weights)

    def state_dict(self):
        return {"weights": self.weights}

    def load_state_dict(self, state):
        self.weights = dict(state["weights"])
