"""Facade textures made from a building's seed: wall material, windows, doors, shop signs, posters.

A texture is grey uint8 with a label image of the same size and a mip pyramid for distant views.
Buildings of one style share the layout of windows and the wall material (so places can look
alike), while the details that local features see (brick phase, dirt, blinds, sign text, posters)
come from the building's own seed. A small poster library is shared across the city on purpose.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .noise import fractal_image, rng_for

DENSITY = 24.0  # texels per metre
MIP_LEVELS = 4

# semantic labels of the label images
VOID, SKY, FACADE, WINDOW, DOOR, SIGN, ROAD, SIDEWALK, MARKING, PROP = range(10)
LABEL_NAMES = ["void", "sky", "facade", "window", "door", "sign", "road", "sidewalk", "lane_marking",
               "street_furniture"]


def _text(img: np.ndarray, text: str, org: tuple[int, int], font: int, scale: float, value: float,
          thickness: int) -> None:
    """Anti-aliased text on a float image (OpenCV draws text on 8-bit images only)."""
    import cv2

    (tw, th), base = cv2.getTextSize(text, font, scale, thickness)
    x0, y0 = max(0, org[0] - 2), max(0, org[1] - th - 2)
    x1, y1 = min(img.shape[1], org[0] + tw + 2), min(img.shape[0], org[1] + base + thickness + 2)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.putText(mask, text, (org[0] - x0, org[1] - y0), font, scale, 255, thickness, cv2.LINE_AA)
    a = mask.astype(np.float32) / 255.0
    roi = img[y0:y1, x0:x1]
    roi[:] = roi * (1 - a) + value * a


@dataclass(frozen=True)
class Style:
    material: int  # 0 brick, 1 plaster, 2 panels, 3 stone blocks
    wall: float  # base brightness
    floor_height: float
    window_w: float
    window_h: float
    window_pitch: float
    frame: float  # frame width in metres
    mullions: int  # 0 none, 1 vertical, 2 cross
    shops: bool


@dataclass
class Texture:
    levels: list[np.ndarray]  # grey mip pyramid, level 0 first
    labels: np.ndarray
    tint: tuple[float, float, float]  # BGR multiplier for the colour camera


def style(world_seed: int, index: int) -> Style:
    r = rng_for(world_seed, 10, index)
    return Style(material=int(r.integers(4)), wall=float(r.uniform(90, 190)), floor_height=float(r.uniform(2.9, 3.8)),
                 window_w=float(r.uniform(0.9, 1.8)), window_h=float(r.uniform(1.2, 2.0)),
                 window_pitch=float(r.uniform(2.4, 4.0)), frame=float(r.uniform(0.06, 0.2)),
                 mullions=int(r.integers(3)), shops=bool(r.random() < 0.7))


@lru_cache(maxsize=16)
def poster(world_seed: int, index: int) -> np.ndarray:
    """A 1.2 x 1.6 m poster of the shared library: shapes, stripes and big letters."""
    import cv2

    r = rng_for(world_seed, 11, index)
    h, w = int(1.6 * DENSITY), int(1.2 * DENSITY)
    img = np.full((h, w), r.uniform(40, 220), np.float32)
    for _ in range(6):
        x, y = int(r.integers(0, w)), int(r.integers(0, h))
        if r.random() < 0.5:
            cv2.circle(img, (x, y), int(r.integers(2, w // 3)), float(r.uniform(0, 255)), -1)
        else:
            cv2.rectangle(img, (x, y), (x + int(r.integers(3, w // 2)), y + int(r.integers(3, h // 3))),
                          float(r.uniform(0, 255)), -1)
    text = "".join(chr(int(c)) for c in r.integers(65, 91, 3))
    _text(img, text, (2, h - 6), cv2.FONT_HERSHEY_DUPLEX, 0.5, float(r.choice([10.0, 245.0])), 1)
    return img


def _wall(material: int, base: float, r: np.random.Generator, h: int, w: int) -> np.ndarray:
    """The bare wall: brick courses, plaster, concrete panels or stone blocks, with dirt at several scales."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    wall = np.full((h, w), base, np.float32)
    if material in (0, 3):  # bricks (0.25 x 0.075 m) or stone blocks (0.8 x 0.4 m), running bond
        bw, bh = (0.25, 0.075) if material == 0 else (0.8, 0.4)
        bw, bh = bw * DENSITY, bh * DENSITY
        row = np.floor(yy / bh)
        shift = (row % 2) * 0.5 * bw + r.uniform(0, bw)
        col = np.floor((xx + shift) / bw)
        ids = (row * 7919 + col * 104729).astype(np.int64) % 997
        jitter = rng_for(int(r.integers(1 << 31)), 0).uniform(-25, 25, 997).astype(np.float32)
        wall += jitter[ids]
        mortar = ((yy % bh) < 1.0) | (((xx + shift) % bw) < 1.0)
        wall[mortar] = base * 0.55 if material == 0 else base * 0.7
    elif material == 2:  # concrete panels with seams
        pw, ph = r.uniform(1.5, 3.0) * DENSITY, r.uniform(1.0, 3.0) * DENSITY
        seam = ((xx % pw) < 1.5) | ((yy % ph) < 1.5)
        wall[seam] *= 0.6
    wall += fractal_image(r, (h, w), (48, 12, 3), (28.0, 14.0, 7.0 if material == 1 else 4.0))
    return wall


def _window(img: np.ndarray, lab: np.ndarray, s: Style, r: np.random.Generator, x: int, y: int, w: int, h: int) -> None:
    import cv2

    f = max(1, int(s.frame * DENSITY))
    frame_val = float(np.clip(s.wall + r.choice([-70.0, 60.0]), 0, 255))
    cv2.rectangle(img, (x - f, y - f), (x + w + f, y + h + f), frame_val, -1)
    glass = float(r.uniform(15, 90))
    img[y:y + h, x:x + w] = glass + np.linspace(0, r.uniform(-20, 40), h, dtype=np.float32)[:, None]
    if r.random() < 0.35:  # blinds half drawn: horizontal slats
        drop = int(h * r.uniform(0.2, 0.9))
        img[y:y + drop, x:x + w] = r.uniform(150, 230)
        img[y:y + drop:3, x:x + w] -= 35
    if r.random() < 0.15:  # a lit room
        img[y + h // 3:y + h, x + w // 4:x + w] += 90
    if s.mullions >= 1:
        cv2.line(img, (x + w // 2, y), (x + w // 2, y + h), frame_val, max(1, f // 2))
    if s.mullions == 2:
        cv2.line(img, (x, y + h // 3), (x + w, y + h // 3), frame_val, max(1, f // 2))
    cv2.rectangle(img, (x - f - 2, y + h + f), (x + w + f + 2, y + h + 2 * f + 2), float(s.wall * 0.7), -1)  # sill
    lab[y:y + h, x:x + w] = WINDOW


def _shop_sign(img: np.ndarray, lab: np.ndarray, r: np.random.Generator, x: int, y: int, w: int, h: int) -> None:
    import cv2

    bg = float(r.uniform(0, 255))
    ink = 255.0 - bg if abs(255 - 2 * bg) > 80 else (0.0 if bg > 128 else 255.0)
    img[y:y + h, x:x + w] = bg
    cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), ink, 1)
    n = max(2, int(w / (0.55 * h)))
    letters = "".join(chr(int(c)) for c in r.integers(65, 91, n))
    font = [cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_TRIPLEX][int(r.integers(3))]
    scale = h / 34.0
    (tw, th), _ = cv2.getTextSize(letters, font, scale, 1)
    _text(img, letters, (x + max(1, (w - tw) // 2), y + (h + th) // 2), font, scale, ink, max(1, int(h / 12)))
    lab[y:y + h, x:x + w] = SIGN


def _paste(img: np.ndarray, lab: np.ndarray, patch: np.ndarray, x: int, y: int) -> None:
    h, w = patch.shape
    h, w = min(h, img.shape[0] - y), min(w, img.shape[1] - x)
    if h > 0 and w > 0:
        img[y:y + h, x:x + w] = patch[:h, :w]
        lab[y:y + h, x:x + w] = SIGN


def facade(world_seed: int, building_seed: int, style_index: int, width_m: float, height_m: float) -> Texture:
    """The front facade of one building, ``width_m`` x ``height_m`` metres."""
    import cv2

    s = style(world_seed, style_index)
    r = rng_for(world_seed, 12, building_seed)
    w, h = max(8, int(round(width_m * DENSITY))), max(8, int(round(height_m * DENSITY)))
    img = _wall(s.material, s.wall + r.uniform(-15, 15), r, h, w)
    lab = np.full((h, w), FACADE, np.uint8)
    ground = int(4.0 * DENSITY) if s.shops else 0
    floors = int((height_m - ground / DENSITY - 0.8) // s.floor_height)
    pitch = s.window_pitch * DENSITY
    cols = max(1, int((w - pitch * 0.4) // pitch))
    x_start = (w - (cols - 1) * pitch - s.window_w * DENSITY) / 2
    ww, wh = int(s.window_w * DENSITY), int(s.window_h * DENSITY)
    for k in range(floors):
        y_floor = h - ground - int((k + 1) * s.floor_height * DENSITY)
        y = y_floor + int(0.9 * DENSITY)
        if k and r.random() < 0.3:  # a cornice line between floors
            cv2.line(img, (0, y_floor), (w, y_floor), float(s.wall * 0.6), 2)
        for c in range(cols):
            if r.random() < 0.06:
                continue  # a bricked-up window
            _window(img, lab, s, r, int(x_start + c * pitch), y, ww, wh)
    if s.shops:
        y_sign = h - ground + int(0.25 * DENSITY)
        pos = int(r.uniform(0.2, 1.0) * DENSITY)
        while pos < w - 2.5 * DENSITY:
            shop = int(r.uniform(3.0, 7.0) * DENSITY)
            shop = min(shop, w - pos - int(0.3 * DENSITY))
            _shop_sign(img, lab, r, pos, y_sign, shop, int(r.uniform(0.6, 0.9) * DENSITY))
            # shop window and door
            gy = y_sign + int(1.1 * DENSITY)
            img[gy:h - int(0.4 * DENSITY), pos + 4:pos + shop - 4] = r.uniform(20, 80)
            lab[gy:h - int(0.4 * DENSITY), pos + 4:pos + shop - 4] = WINDOW
            dx = pos + int(r.uniform(0.2, 0.6) * shop)
            cv2.rectangle(img, (dx, gy + 4), (dx + int(1.0 * DENSITY), h - 1), float(r.uniform(30, 200)), -1)
            lab[gy + 4:h, dx:dx + int(1.0 * DENSITY)] = DOOR
            pos += shop + int(r.uniform(0.3, 1.5) * DENSITY)
    else:
        dx = int(r.uniform(0.2, 0.7) * max(1, w - DENSITY * 1.5))
        cv2.rectangle(img, (dx, h - int(2.3 * DENSITY)), (dx + int(1.3 * DENSITY), h - 1), float(r.uniform(20, 120)), -1)
        lab[h - int(2.3 * DENSITY):h, dx:dx + int(1.3 * DENSITY)] = DOOR
    if r.random() < 0.5:  # one poster from the shared library
        p = poster(world_seed, int(r.integers(16)) % 8)
        _paste(img, lab, p, int(r.uniform(0, max(1, w - p.shape[1]))), h - p.shape[0] - int(0.5 * DENSITY))
    for _ in range(int(r.integers(0, 3))):  # unique graffiti tags near the ground
        x, y = int(r.integers(0, max(1, w - 60))), int(h - r.uniform(0.5, 1.8) * DENSITY)
        text = "".join(chr(int(c)) for c in r.integers(65, 91, int(r.integers(2, 6))))
        _text(img, text, (x, y), cv2.FONT_HERSHEY_SCRIPT_SIMPLEX, float(r.uniform(0.5, 1.0)), float(r.uniform(0, 255)), 2)
    return _finish(img, lab, r)


def side_wall(world_seed: int, building_seed: int, style_index: int, width_m: float, height_m: float) -> Texture:
    """A side or back wall: the building's material with a few windows."""
    s = style(world_seed, style_index)
    r = rng_for(world_seed, 13, building_seed)
    w, h = max(8, int(round(width_m * DENSITY))), max(8, int(round(height_m * DENSITY)))
    img = _wall(s.material, s.wall * 0.85, r, h, w)
    lab = np.full((h, w), FACADE, np.uint8)
    ww, wh = int(s.window_w * DENSITY * 0.7), int(s.window_h * DENSITY * 0.7)
    for k in range(int((height_m - 1) // (s.floor_height * 2))):
        y = h - int((k + 1) * 2 * s.floor_height * DENSITY)
        x = int(r.uniform(0.1, 0.8) * max(1, w - ww))
        if y > 4 and x + ww < w:
            _window(img, lab, s, r, x, y, ww, wh)
    return _finish(img, lab, r)


def _finish(img: np.ndarray, lab: np.ndarray, r: np.random.Generator) -> Texture:
    import cv2

    grey = np.clip(img, 0, 255).astype(np.uint8)
    levels = [grey]
    for _ in range(MIP_LEVELS - 1):
        prev = levels[-1]
        if min(prev.shape) < 4:
            break
        levels.append(cv2.pyrDown(prev))
    tint = tuple(float(v) for v in r.uniform(0.75, 1.2, 3))
    return Texture(levels, lab, tint)  # type: ignore[arg-type]
