"""The training objective: GUP Net's loss terms and its hierarchical task learning (HTL) weights."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..model.losses import focal_loss, heading_loss, laplacian_aleatoric_loss

# each 3D task waits for the tasks it is computed from (GUP Net, sec. 3.3)
TASK_PARENTS = {"heatmap": (), "offset2d": (), "size2d": (),
                "offset3d": ("offset2d", "size2d"), "size3d": ("offset2d", "size2d"),
                "heading": ("offset2d", "size2d"), "depth": ("offset2d", "size2d", "size3d")}
TERMS = tuple(TASK_PARENTS)


def gather_rois(batch: dict):
    """GT 2D boxes of the batch as ``(N, 5)`` ROIs with their classes and the flat (image, slot) mask."""
    mask = batch["mask"]
    b_idx = torch.arange(mask.shape[0], device=mask.device)[:, None].expand_as(mask)[mask]
    boxes = torch.cat([b_idx[:, None].to(batch["box2d"].dtype), batch["box2d"][mask]], dim=1)
    return boxes, batch["cls"][mask], mask


def _at(dense: torch.Tensor, index: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(B, C, h, w)`` map read at flat cell ``index (B, n)`` -> ``(N, C)`` for the masked slots."""
    B, C = dense.shape[:2]
    flat = dense.reshape(B, C, -1)
    vals = flat.gather(2, index[:, None, :].expand(-1, C, -1)).permute(0, 2, 1)
    return vals[mask]


def loss_terms(out: dict, batch: dict, *, stride: int = 4, branch_weight: float = 0.0) -> dict:
    """Per-task losses (scalars) of one batch. With ``branch_weight`` > 0 the regressed and the
    ground depth get their own Laplacian losses too (``charm3r_aux``), added to the depth term."""
    mask, index = batch["mask"], batch["index"]
    r = out["rois"]
    t = {"heatmap": focal_loss(out["heatmap"].float(), batch["heatmap"])}
    if int(mask.sum()) == 0:
        zero = out["heatmap"].sum() * 0 + sum(v.sum() * 0 for v in r.values())
        return t | {k: zero for k in TERMS[1:]}
    t["offset2d"] = F.l1_loss(_at(out["offset2d"].float(), index, mask), batch["offset2d"][mask])
    size_cells = (batch["size2d"][mask] / stride).clamp(min=0.25)
    t["size2d"] = F.l1_loss(_at(out["size2d"].float(), index, mask), torch.log(size_cells))
    t["offset3d"] = F.l1_loss(r["offset3d"], batch["offset3d"][mask])
    dims_gt = batch["dims_hwl"][mask]
    t["size3d"] = (laplacian_aleatoric_loss(r["dims_hwl"][:, 0], dims_gt[:, 0], r["h_logvar"])
                   + F.l1_loss(r["dims_hwl"][:, 1:], dims_gt[:, 1:]) * 2 / 3)
    t["heading"] = heading_loss(r["heading"], batch["heading_bin"][mask], batch["heading_res"][mask])
    z_gt = batch["depth_m"][mask]
    depth = laplacian_aleatoric_loss(r["z"], z_gt, r["z_logvar"])
    if branch_weight > 0:
        depth = depth + branch_weight * (laplacian_aleatoric_loss(r["z_reg"], z_gt, r["lv_reg"])
                                         + laplacian_aleatoric_loss(r["z_ground"], z_gt, r["lv_ground"]))
    t["depth"] = depth
    return t


class HierarchicalTaskWeights:
    """GUP Net's hierarchical task learning, from its paper's description.

    After each epoch the mean loss of every task is recorded. Once ``window`` epochs are known, a
    task's learning progress is ``c = 1 - clamp(rate / first_rate, 0, 1)``, where ``rate`` is its mean
    loss decrease per epoch over the last ``window`` epochs and ``first_rate`` that of the first full
    window: ``c`` is near 0 while a task still falls fast and near 1 once it has converged. A child
    task's weight is ``prod(c_parent) ** (1 - t)`` with ``t = (epoch - window) / (epochs - window)``,
    so every weight reaches 1 by the end; before the window fills, child tasks have weight 0. Tasks
    without parents always weigh 1.
    """

    def __init__(self, *, total_epochs: int, window: int = 5, parents=TASK_PARENTS):
        self.total, self.window, self.parents = total_epochs, window, dict(parents)
        self.history: list[dict[str, float]] = []
        self.first_rate: dict[str, float] | None = None
        self.weights = {k: (1.0 if not p else 0.0) for k, p in self.parents.items()}

    def end_epoch(self, epoch: int, mean_losses: dict[str, float]) -> dict[str, float]:
        """Record epoch ``epoch``'s (0-based) mean losses; returns the weights for the next epoch."""
        self.history = (self.history + [{k: float(mean_losses[k]) for k in self.parents}])[-self.window:]
        if len(self.history) < self.window:
            return self.weights
        rate = {k: (self.history[0][k] - self.history[-1][k]) / (self.window - 1) for k in self.parents}
        if self.first_rate is None:
            self.first_rate = rate
        progress = {}
        for k in self.parents:
            first = self.first_rate[k]
            ratio = rate[k] / first if first > 0 else 0.0
            progress[k] = 1.0 - min(max(ratio, 0.0), 1.0)
        done = epoch + 1
        t = min(max((done - self.window) / max(self.total - self.window, 1), 0.0), 1.0)
        for k, ps in self.parents.items():
            if ps:
                c = 1.0
                for p in ps:
                    c *= progress[p]
                self.weights[k] = c ** (1.0 - t) if t < 1.0 else 1.0
        return dict(self.weights)

    def state_dict(self) -> dict:
        return {"history": self.history, "first_rate": self.first_rate, "weights": self.weights}

    def load_state_dict(self, state: dict) -> None:
        self.history = [dict(h) for h in state["history"]]
        self.first_rate = dict(state["first_rate"]) if state["first_rate"] is not None else None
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
