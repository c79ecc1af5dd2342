"""Procedural low-poly road users: five car body types, pedestrians and cyclists.

Sizes are drawn around the class means of the authors' CARLA data (SPEC section 4) with real
spread: cars 3.6 to 5.6 m long and 1.4 to 2.0 m tall, pedestrians 1.5 to 1.95 m of varied build.
Each builder returns a :class:`SceneObject` whose ``dims_hwl`` is the exact box around its parts.
"""

from __future__ import annotations

import math

import numpy as np

from .parts import Part, SceneObject, centred

CAR_BODY_TYPES = ("hatchback", "sedan", "suv", "pickup", "van")
_TYPE_PROBS = (0.25, 0.3, 0.2, 0.12, 0.13)

# (length range, height range, width range) per body type, metres
_CAR_SIZES = {
    "hatchback": ((3.6, 4.3), (1.40, 1.60), (1.65, 1.85)),
    "sedan": ((4.3, 5.1), (1.40, 1.55), (1.75, 1.95)),
    "suv": ((4.3, 5.0), (1.65, 1.90), (1.85, 2.05)),
    "pickup": ((5.0, 5.6), (1.75, 1.95), (1.90, 2.10)),
    "van": ((4.6, 5.6), (1.85, 2.00), (1.90, 2.10)),
}

_GLASS = (0.12, 0.14, 0.18, 1.0)
_TYRE = (0.06, 0.06, 0.06, 1.0)


def _jitter(rng, rgb, amount=0.08):
    return tuple(float(np.clip(c + rng.uniform(-amount, amount), 0, 1)) for c in rgb) + (1.0,)


def _prism(profile, width, rgba, pos=(0.0, 0.0, 0.0)):
    return Part("prism", (float(width),), pos=pos, rgba=rgba,
                profile=tuple((float(x), float(z)) for x, z in profile))


def make_car(rng: np.random.Generator, palette, body_type: str | None = None) -> SceneObject:
    """A car (``Van`` class for vans) with body, cabin with glass, and four wheels."""
    if body_type is None:
        body_type = CAR_BODY_TYPES[rng.choice(len(CAR_BODY_TYPES), p=_TYPE_PROBS)]
    (l0, l1), (h0, h1), (w0, w1) = _CAR_SIZES[body_type]
    length, height, width = rng.uniform(l0, l1), rng.uniform(h0, h1), rng.uniform(w0, w1)
    colour = _jitter(rng, palette[rng.integers(len(palette))], 0.05)
    r_wheel = rng.uniform(0.30, 0.38) if body_type in ("suv", "pickup", "van") else rng.uniform(0.28, 0.33)
    clearance = r_wheel * rng.uniform(0.55, 0.75)
    belt = clearance + (height - clearance) * (rng.uniform(0.45, 0.55) if body_type != "van" else 0.5)
    hl = length / 2
    parts = []
    nose = rng.uniform(0.05, 0.15) * length
    # lower body: a prism with a sloped nose
    lower = [(-hl, clearance), (hl, clearance), (hl, belt - 0.15), (hl - nose * 0.4, belt),
             (-hl, belt)]
    parts.append(_prism(lower, width, colour))
    cab_w = width * rng.uniform(0.82, 0.9)
    if body_type == "hatchback":
        front, rear = hl - rng.uniform(0.30, 0.38) * length, -hl + 0.05
        cab = [(rear, belt), (front, belt), (front - 0.35, height), (rear + 0.35, height), (rear, belt + 0.35)]
    elif body_type == "sedan":
        front, rear = hl - rng.uniform(0.30, 0.36) * length, -hl + rng.uniform(0.2, 0.26) * length
        cab = [(rear, belt), (front, belt), (front - 0.45, height), (rear + 0.35, height)]
    elif body_type == "suv":
        front, rear = hl - rng.uniform(0.25, 0.3) * length, -hl + 0.05
        cab = [(rear, belt), (front, belt), (front - 0.3, height), (rear, height)]
    elif body_type == "pickup":
        front, rear = hl - rng.uniform(0.25, 0.3) * length, hl - rng.uniform(0.55, 0.6) * length
        cab = [(rear, belt), (front, belt), (front - 0.3, height), (rear, height)]
        bed_h = belt + 0.2
        parts.append(Part("box", (0.04, width / 2, 0.1), pos=(-hl + 0.04, 0.0, belt + 0.1), rgba=colour))
        for side in (-1, 1):
            parts.append(Part("box", ((rear + hl) / 2, 0.04, 0.1),
                              pos=((rear - hl) / 2, side * (width / 2 - 0.04), bed_h - 0.1), rgba=colour))
    else:  # van: one box
        front, rear = hl - rng.uniform(0.08, 0.14) * length, -hl
        cab = [(rear, belt), (front, belt), (front - 0.4, height), (rear, height)]
    parts.append(_prism(cab, cab_w, colour))
    # glass: slightly wider strip across the cabin's window band
    g0, g1 = belt + 0.05, height - 0.08
    win = [(max(rear + 0.1, cab[0][0] + 0.1), g0), (front - 0.05, g0), (front - 0.05 - 0.45 * (g1 - g0) / max(height - belt, 0.3), g1),
           (rear + 0.15, g1)]
    parts.append(_prism(win, cab_w + 0.02, _GLASS))
    axle = hl - rng.uniform(0.16, 0.2) * length
    tyre_w = 0.22
    for ax in (axle, -axle + rng.uniform(-0.05, 0.1)):
        for side in (-1, 1):
            parts.append(Part("cylinder", (r_wheel, tyre_w), pos=(ax, side * (width / 2 - tyre_w / 2), r_wheel),
                              euler=(math.pi / 2, 0.0, 0.0), rgba=_TYRE))
    cls = "Van" if body_type == "van" else "Car"
    return centred(SceneObject(cls=cls, parts=parts, dims_hwl=(0, 0, 0)))


def make_pedestrian(rng: np.random.Generator, palette) -> SceneObject:
    """A walking person: legs at a stride, torso, arms, head."""
    height = rng.uniform(1.5, 1.95)
    build = rng.uniform(0.8, 1.25)
    shoulder = 0.40 * build * height / 1.75
    depth = 0.24 * build
    leg_len = 0.47 * height
    stride = rng.uniform(0.0, 0.45)
    head_r = 0.06 * height
    torso_h = height - leg_len - 2 * head_r - 0.04
    shirt = _jitter(rng, palette[rng.integers(len(palette))])
    trousers = _jitter(rng, (0.15, 0.17, 0.25), 0.1)
    skin = _jitter(rng, (0.78, 0.6, 0.48), 0.12)
    parts = []
    tilt = math.atan2(stride / 2, leg_len)
    half_leg = leg_len / 2 / math.cos(tilt)
    for side, sign in ((-1, 1), (1, -1)):
        parts.append(Part("box", (0.07 * build, 0.07 * build, half_leg),
                          pos=(sign * stride / 4, side * shoulder / 4, leg_len / 2),
                          euler=(0.0, sign * tilt, 0.0), rgba=trousers))
    parts.append(Part("box", (depth / 2, shoulder / 2 * 0.85, torso_h / 2),
                      pos=(0.0, 0.0, leg_len + torso_h / 2), rgba=shirt))
    arm = 0.055 * build
    for side in (-1, 1):
        parts.append(Part("box", (arm, arm, torso_h * 0.45), pos=(0.0, side * (shoulder / 2 - arm), leg_len + torso_h * 0.5),
                          rgba=shirt))
    parts.append(Part("sphere", (head_r,), pos=(0.0, 0.0, height - head_r), rgba=skin))
    return centred(SceneObject(cls="Pedestrian", parts=parts, dims_hwl=(0, 0, 0)))


def make_cyclist(rng: np.random.Generator, palette) -> SceneObject:
    """A bicycle (two wheels, frame) with a rider leaning forward."""
    wheel_r = rng.uniform(0.32, 0.36)
    base = rng.uniform(1.0, 1.1)
    length = base + 2 * wheel_r
    rider_h = rng.uniform(1.6, 1.9)
    height = min(rider_h * 0.95, 1.95)
    frame_c = _jitter(rng, palette[rng.integers(len(palette))])
    shirt = _jitter(rng, palette[rng.integers(len(palette))])
    parts = []
    for x in (base / 2, -base / 2):
        parts.append(Part("cylinder", (wheel_r, 0.05), pos=(x, 0.0, wheel_r), euler=(math.pi / 2, 0, 0), rgba=_TYRE))
    parts.append(Part("box", (base / 2, 0.03, 0.03), pos=(0.0, 0.0, wheel_r + 0.25), rgba=frame_c))
    parts.append(Part("box", (0.03, 0.03, 0.25), pos=(-base * 0.15, 0.0, wheel_r + 0.25), rgba=frame_c))
    seat_z = wheel_r + 0.5
    torso = height - seat_z - 0.22
    parts.append(Part("box", (0.12, 0.06, seat_z / 2), pos=(-base * 0.05, 0.0, seat_z / 2), rgba=(0.15, 0.15, 0.2, 1)))
    parts.append(Part("box", (0.12, 0.18, torso / 2), pos=(0.0, 0.0, seat_z + torso / 2 - 0.02),
                      euler=(0.0, 0.35, 0.0), rgba=shirt))
    parts.append(Part("sphere", (0.11,), pos=(0.12, 0.0, height - 0.11), rgba=_jitter(rng, (0.78, 0.6, 0.48), 0.12)))
    return centred(SceneObject(cls="Cyclist", parts=parts, dims_hwl=(0, 0, 0)))
