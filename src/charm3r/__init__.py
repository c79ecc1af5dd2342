"""charm3r: monocular 3D object detection that stays accurate when the camera height changes."""

__version__ = "0.1.0"
