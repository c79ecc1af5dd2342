"""Pictures: an image with 3D boxes drawn, beside a bird's-eye view (used by ``charm3r show``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .data.kitti import Object3D
from .geometry import BOX_EDGES, Camera, box3d_corners, project_points

CLASS_COLOURS = {"Car": "tab:green", "Van": "tab:olive", "Pedestrian": "tab:orange", "Cyclist": "tab:cyan"}


def draw_scene(image: np.ndarray, camera: Camera, groups: dict[str, list[Object3D]], out: str | Path,
               *, title: str = "", bev_range_m: tuple = (-25.0, 25.0, 0.0, 75.0)) -> None:
    """Save ``image`` with each group's boxes (e.g. ``{"GT": gt, "Source": pred}``) and a BEV panel.

    The first group is drawn per class colour in solid lines; further groups use dashed lines in
    one colour each.
    """
    h, w = image.shape[:2]
    fig, (ax_img, ax_bev) = new_figure((10 + 4 * w / max(h, 1) * 0.4, 5), ncols=2,
                                       gridspec_kw={"width_ratios": [w / h * 1.0, 0.8]})
    ax_img.imshow(image)
    ax_img.set_xlim(0, w - 1)
    ax_img.set_ylim(h - 1, 0)
    ax_img.axis("off")
    extra_colours = ["tab:red", "tab:blue", "tab:purple", "tab:brown"]
    for g, (name, objects) in enumerate(groups.items()):
        style = "-" if g == 0 else "--"
        for o in objects:
            colour = CLASS_COLOURS.get(o.cls, "white") if g == 0 else extra_colours[(g - 1) % 4]
            corners = box3d_corners(o.location[None], o.dims_hwl[None], np.array([o.rotation_y]))[0]
            if (corners[:, 2] > 0.1).all():
                uv = project_points(corners, camera.K)
                for a, b in BOX_EDGES:
                    ax_img.plot(uv[[a, b], 0], uv[[a, b], 1], style, color=colour, lw=1)
            bev = corners[[0, 1, 2, 3, 0]][:, [0, 2]]
            ax_bev.plot(bev[:, 0], bev[:, 1], style, color=colour, lw=1,
                        label=name if o is objects[0] else None)
            ax_bev.plot(bev[:2, 0], bev[:2, 1], "-", color=colour, lw=2.5)  # front edge
    x0, x1, z0, z1 = bev_range_m
    fov = np.arctan2(np.array([0, w - 1]) - camera.K[0, 2], camera.K[0, 0])
    for a in fov:
        ax_bev.plot([0, np.tan(a) * z1], [0, z1], ":", color="grey", lw=0.8)
    ax_bev.plot([0], [0], "k^")
    ax_bev.set_xlim(x0, x1)
    ax_bev.set_ylim(z0, z1)
    ax_bev.set_aspect("equal")
    ax_bev.set_xlabel("x (m)")
    ax_bev.set_ylabel("z (m)")
    ax_bev.grid(alpha=0.3)
    if ax_bev.get_legend_handles_labels()[0]:
        ax_bev.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, out, dpi=100)


def new_figure(figsize, **subplots):
    """A matplotlib ``Figure`` and its axes (``Figure.subplots(**subplots)``), made without pyplot, so
    a notebook's backend and figure list are left alone."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(**subplots)


def save_figure(fig, path, *, dpi: int = 120) -> None:
    """Write ``fig`` as a PNG, atomically."""
    import io

    from ._io import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic_write_bytes(path, buf.getvalue())
