"""The KITTI devkit's matching loop, compiled with numba (CPU).

This is the devkit's ``compute_statistics`` (greedy matching of each ground truth to the best
detection above the IoU threshold, ignored boxes, DontCare suppression of false positives in the 2D
metric, AOS similarity) run over every frame of a dataset in one call. Boxes of all frames are
concatenated; ``*_off`` arrays give each frame's slice, and ``ov`` holds each frame's
``(n_det, n_gt)`` overlap matrix flattened at ``ov_off[f]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

NO_DETECTION = -10000000.0


@njit(cache=True)
def _frame(f, ov, ov_off, gt_off, dt_off, ign_gt, ign_dt, score, gt_alpha, dt_alpha, dt_box, dc_box, dc_off,
           min_overlap, thresh, compute_fp, compute_aos, assigned, ign_thr, tp_scores, n_tp_start):
    g0 = gt_off[f]
    ng = gt_off[f + 1] - g0
    d0 = dt_off[f]
    nd = dt_off[f + 1] - d0
    base = ov_off[f]
    for j in range(nd):
        assigned[j] = False
        ign_thr[j] = compute_fp and score[d0 + j] < thresh
    tp = 0
    fp = 0
    fn = 0
    sim = 0.0
    n_tp = n_tp_start
    for i in range(ng):
        ig = ign_gt[g0 + i]
        if ig == -1:
            continue
        det_idx = -1
        valid = NO_DETECTION
        max_ov = 0.0
        assigned_ignored = False
        for j in range(nd):
            idj = ign_dt[d0 + j]
            if idj == -1 or assigned[j] or ign_thr[j]:
                continue
            o = ov[base + j * ng + i]
            s = score[d0 + j]
            if (not compute_fp) and o > min_overlap and s > valid:
                det_idx = j
                valid = s
            elif compute_fp and o > min_overlap and (o > max_ov or assigned_ignored) and idj == 0:
                max_ov = o
                det_idx = j
                valid = 1.0
                assigned_ignored = False
            elif compute_fp and o > min_overlap and valid == NO_DETECTION and idj == 1:
                det_idx = j
                valid = 1.0
                assigned_ignored = True
        if valid == NO_DETECTION and ig == 0:
            fn += 1
        elif valid != NO_DETECTION and (ig == 1 or ign_dt[d0 + det_idx] == 1):
            assigned[det_idx] = True
        elif valid != NO_DETECTION:
            tp += 1
            tp_scores[n_tp] = score[d0 + det_idx]
            n_tp += 1
            if compute_aos:
                sim += (1.0 + math.cos(gt_alpha[g0 + i] - dt_alpha[d0 + det_idx])) / 2.0
            assigned[det_idx] = True
    if compute_fp:
        for j in range(nd):
            idj = ign_dt[d0 + j]
            if not (assigned[j] or idj == -1 or idj == 1 or ign_thr[j]):
                fp += 1
        n_stuff = 0
        for k in range(dc_off[f], dc_off[f + 1]):  # only filled for the 2D metric
            for j in range(nd):
                idj = ign_dt[d0 + j]
                if assigned[j] or idj == -1 or idj == 1 or ign_thr[j]:
                    continue
                x1 = max(dt_box[d0 + j, 0], dc_box[k, 0])
                y1 = max(dt_box[d0 + j, 1], dc_box[k, 1])
                x2 = min(dt_box[d0 + j, 2], dc_box[k, 2])
                y2 = min(dt_box[d0 + j, 3], dc_box[k, 3])
                area = (dt_box[d0 + j, 2] - dt_box[d0 + j, 0]) * (dt_box[d0 + j, 3] - dt_box[d0 + j, 1])
                if x2 > x1 and y2 > y1 and area > 0 and (x2 - x1) * (y2 - y1) / area > min_overlap:
                    assigned[j] = True
                    n_stuff += 1
        fp -= n_stuff
    if not (tp > 0 or fp > 0):
        sim = -1.0
    return tp, fp, fn, sim, n_tp


@njit(cache=True)
def _buffers(n_frames, gt_off, dt_off):
    """Per-frame scratch: detection flags sized for the largest frame, and room for every TP score
    (or for one frame's detection scores)."""
    max_dt = 1
    for f in range(n_frames):
        max_dt = max(max_dt, dt_off[f + 1] - dt_off[f])
    return (np.zeros(max_dt, dtype=np.bool_), np.zeros(max_dt, dtype=np.bool_),
            np.empty(max(gt_off[n_frames], max_dt) + 1))


@njit(cache=True)
def collect_tp_scores(n_frames, ov, ov_off, gt_off, dt_off, ign_gt, ign_dt, score, gt_alpha, dt_alpha,
                      dt_box, dc_box, dc_off, min_overlap):
    """Pass 1: scores of the true positives at threshold 0 (compute_fp off), over all frames."""
    assigned, ign_thr, out = _buffers(n_frames, gt_off, dt_off)
    n = 0
    for f in range(n_frames):
        _, _, _, _, n = _frame(f, ov, ov_off, gt_off, dt_off, ign_gt, ign_dt, score, gt_alpha, dt_alpha, dt_box,
                               dc_box, dc_off, min_overlap, 0.0, False, False, assigned, ign_thr, out, n)
    return out[:n]


@njit(cache=True)
def get_thresholds(scores, num_gt, num_sample_pts=41):
    """The devkit's score thresholds: one per recall position reached, from high to low scores."""
    s = np.sort(scores)[::-1]
    out = np.empty(len(s))
    k = 0
    current = 0.0
    for i in range(len(s)):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < len(s) - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < len(s) - 1:
            continue
        out[k] = s[i]
        k += 1
        current += 1.0 / (num_sample_pts - 1.0)
    return out[:k]


@njit(cache=True, parallel=True)
def precision_recall(n_frames, thresholds, ov, ov_off, gt_off, dt_off, ign_gt, ign_dt, score, gt_alpha,
                     dt_alpha, dt_box, dc_box, dc_off, min_overlap, compute_aos):
    """Pass 2: ``(T, 4)`` sums of tp, fp, fn, similarity at each threshold.

    A frame's matching depends on the threshold only through which of its detections of this
    class pass it. The thresholds fall, so that set only grows: where no detection of the frame
    lies between two thresholds, the frame's counts are those of the previous threshold and are
    reused instead of matched again. Frames are matched in parallel; their counts are then summed
    in frame order, as the devkit sums them.
    """
    T = len(thresholds)
    per_frame = np.zeros((n_frames, T, 4))
    for f in prange(n_frames):
        nd = dt_off[f + 1] - dt_off[f]
        if nd > 0 or gt_off[f + 1] > gt_off[f]:
            assigned = np.zeros(max(nd, 1), dtype=np.bool_)
            ign_thr = np.zeros(max(nd, 1), dtype=np.bool_)
            scratch = np.empty(nd + gt_off[f + 1] - gt_off[f] + 1)
            n_cand = 0  # the frame's detections of this class, scores from high to low
            for j in range(dt_off[f], dt_off[f + 1]):
                if ign_dt[j] != -1:
                    scratch[n_cand] = score[j]
                    n_cand += 1
            cand = np.sort(scratch[:n_cand])[::-1]
            passing = -1  # how many of them passed the previous threshold
            n_pass = 0
            tp, fp, fn, sim = 0, 0, 0, -1.0
            for t in range(T):
                while n_pass < n_cand and cand[n_pass] >= thresholds[t]:
                    n_pass += 1
                if n_pass != passing:
                    tp, fp, fn, sim, _ = _frame(f, ov, ov_off, gt_off, dt_off, ign_gt, ign_dt, score, gt_alpha,
                                                dt_alpha, dt_box, dc_box, dc_off, min_overlap, thresholds[t], True,
                                                compute_aos, assigned, ign_thr, scratch, 0)
                    passing = n_pass
                per_frame[f, t, 0] = tp
                per_frame[f, t, 1] = fp
                per_frame[f, t, 2] = fn
                per_frame[f, t, 3] = sim
    pr = np.zeros((T, 4))
    for f in range(n_frames):
        if dt_off[f + 1] > dt_off[f] or gt_off[f + 1] > gt_off[f]:
            for t in range(T):
                pr[t, 0] += per_frame[f, t, 0]
                pr[t, 1] += per_frame[f, t, 1]
                pr[t, 2] += per_frame[f, t, 2]
                if per_frame[f, t, 3] != -1.0:
                    pr[t, 3] += per_frame[f, t, 3]
    return pr
