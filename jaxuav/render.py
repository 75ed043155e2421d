"""A top-down RGB picture of one network state, drawn with numpy only (no plotting library).

Drones are filled discs in one colour each, users are black squares, and a line in
the serving drone's colour joins every user to the drone it is associated with
(nearest drone, docs/model.md A10). The drone lattice is drawn as grey dots. North (+y) is up.
"""

from __future__ import annotations

import numpy as np

from jaxuav.config import EnvConfig

#: One RGB colour per drone, cycled when there are more drones than colours.
UAV_COLOURS = np.array(
    [
        (31, 119, 180),
        (214, 39, 40),
        (44, 160, 44),
        (148, 103, 189),
        (255, 127, 14),
        (23, 190, 207),
    ],
    np.uint8,
)


def _to_pixels(xy_m: np.ndarray, cfg: EnvConfig, size: int, margin: int) -> np.ndarray:
    """``[N, 2]`` metres to ``[N, 2]`` integer ``(row, col)`` pixels; +y is up."""
    scale = (size - 1 - 2 * margin) / cfg.area_m
    col = margin + xy_m[:, 0] * scale
    row = size - 1 - margin - xy_m[:, 1] * scale
    return np.stack([row, col], axis=-1).round().astype(int)


def _disc(image: np.ndarray, centre: np.ndarray, radius: int, colour) -> None:
    rows, cols = np.ogrid[: image.shape[0], : image.shape[1]]
    inside = (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2 <= radius**2
    image[inside] = colour


def _square(image: np.ndarray, centre: np.ndarray, half: int, colour) -> None:
    r0, c0 = np.maximum(centre - half, 0)
    image[r0 : centre[0] + half + 1, c0 : centre[1] + half + 1] = colour


def _line(image: np.ndarray, start: np.ndarray, end: np.ndarray, colour) -> None:
    steps = int(np.abs(end - start).max()) + 1
    t = np.linspace(0.0, 1.0, steps)[:, None]
    points = (start + t * (end - start)).round().astype(int)
    for dr, dc in ((0, 0), (1, 0), (0, 1)):  # two pixels wide, visible at small sizes
        r = np.clip(points[:, 0] + dr, 0, image.shape[0] - 1)
        c = np.clip(points[:, 1] + dc, 0, image.shape[1] - 1)
        image[r, c] = colour


def render_rgb(
    uav_xy_m: np.ndarray,
    user_xy_m: np.ndarray,
    association: np.ndarray,
    cfg: EnvConfig,
    size: int = 400,
) -> np.ndarray:
    """Draw one state.

    Args:
      uav_xy_m: ``[num_uavs, 2]`` m drone ground positions.
      user_xy_m: ``[num_users, 2]`` m user positions.
      association: ``[num_users]`` int serving-drone index per user.
      cfg: the environment's static configuration (area and lattice).
      size: image side in pixels.

    Returns:
      ``[size, size, 3]`` uint8 RGB image.
    """
    uav_xy_m, user_xy_m = np.asarray(uav_xy_m, float), np.asarray(user_xy_m, float)
    association = np.asarray(association, int)
    if uav_xy_m.shape != (cfg.num_uavs, 2) or user_xy_m.shape != (cfg.num_users, 2):
        raise ValueError(
            f"uav_xy_m {uav_xy_m.shape} / user_xy_m {user_xy_m.shape} are out of range: "
            f"allowed ({cfg.num_uavs}, 2) / ({cfg.num_users}, 2)"
        )
    margin = max(4, size // 40)
    image = np.full((size, size, 3), 255, np.uint8)
    ticks = np.arange(cfg.lattice_side) * cfg.lattice_spacing_m
    lattice = np.stack(np.meshgrid(ticks, ticks), axis=-1).reshape(-1, 2)
    for point in _to_pixels(lattice, cfg, size, margin):
        _square(image, point, 0, (200, 200, 200))
    uav_px = _to_pixels(uav_xy_m, cfg, size, margin)
    user_px = _to_pixels(user_xy_m, cfg, size, margin)
    colours = UAV_COLOURS[np.arange(cfg.num_uavs) % len(UAV_COLOURS)]
    for g, a in enumerate(association):
        _line(image, user_px[g], uav_px[a], colours[a])
    for a, centre in enumerate(uav_px):
        _disc(image, centre, max(3, size // 40), colours[a])
    for centre in user_px:
        _square(image, centre, max(2, size // 80), (0, 0, 0))
    return image
