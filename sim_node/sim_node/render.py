"""Top-down RGB frames of one environment: road, lane lines, cars and the planned path.

Pure numpy, no window system: the frame is an (H, W, 3) uint8 array that Gymnasium's
``render()`` returns and ``save_png`` writes. The view follows the ego; the lateral scale is
larger than the longitudinal one so that a 7 m road and 250 m of it both stay readable.
"""

import numpy as np

EGO_RGB = (220, 40, 40)
SLOW_RGB = (40, 110, 220)
ONCOMING_RGB = (240, 150, 20)
PATH_RGB = (250, 230, 60)
ROAD_RGB = (70, 70, 75)
GRASS_RGB = (120, 160, 100)
LINE_RGB = (235, 235, 235)


def render_frame(world, scenario, path, index=0, behind_m=50.0, ahead_m=200.0,
                 px_per_m_x=4.0, px_per_m_y=7.0, margin_px=16):
    """Draw environment ``index`` of a ``WorldState`` batch; returns an (H, W, 3) uint8 frame.

    ``path`` is the simulator's ``QuinticPath`` batch; the ego's planned path is drawn from the
    ego to 20 m past its target point (straight beyond it). The road has the episode's lanes
    (``world.n_lanes``).
    """
    n_lanes = int(world.n_lanes[index])
    road_w = n_lanes * scenario.lane_width_m
    width = int(round((behind_m + ahead_m) * px_per_m_x))
    height = int(round(road_w * px_per_m_y)) + 2 * margin_px
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = GRASS_RGB
    x_left = float(world.ego_x_m[index]) - behind_m

    def col(x):
        return np.round((np.asarray(x) - x_left) * px_per_m_x).astype(int)

    def row(y):
        return np.round(margin_px + (road_w - np.asarray(y)) * px_per_m_y).astype(int)

    def fill(x0, x1, y0, y1, rgb):
        c0, c1 = np.clip(col([x0, x1]), 0, width)
        r0, r1 = np.clip(row([y1, y0]), 0, height)
        if c1 > c0 and r1 > r0:
            img[r0:r1, c0:c1] = rgb

    fill(x_left, x_left + behind_m + ahead_m, 0.0, road_w, ROAD_RGB)
    line_half = 0.075
    for k in range(n_lanes + 1):
        y = k * scenario.lane_width_m
        if k in (0, n_lanes):
            fill(x_left, x_left + behind_m + ahead_m, y - line_half, y + line_half, LINE_RGB)
        else:
            start = np.floor(x_left / 12.0) * 12.0
            for xs in np.arange(start, x_left + behind_m + ahead_m, 12.0):
                fill(xs, xs + 6.0, y - line_half, y + line_half, LINE_RGB)
    for j in np.flatnonzero(world.present[index]):
        rgb = SLOW_RGB if world.vx_mps[index, j] >= 0.0 else ONCOMING_RGB
        x, y = world.x_m[index, j], world.y_m[index, j]
        hl, hw = 0.5 * world.length_m[index, j], 0.5 * world.width_m[index, j]
        fill(x - hl, x + hl, y - hw, y + hw, rgb)
    one = path.take([index])
    ego_x = float(world.ego_x_m[index])
    xs = np.linspace(ego_x, max(float(one.end_x_m[0]), ego_x) + 20.0, 160)
    ys = one.evaluate(xs[None, :])[0][0]
    cs, rs = col(xs), row(ys)
    ok = (cs >= 0) & (cs < width - 1) & (rs >= 1) & (rs < height - 1)
    for dr in (-1, 0, 1):
        img[rs[ok] + dr, cs[ok]] = PATH_RGB
    x, y = world.ego_x_m[index], world.ego_y_m[index]
    hl, hw = 0.5 * world.ego_length_m[index], 0.5 * world.ego_width_m[index]
    fill(x - hl, x + hl, y - hw, y + hw, EGO_RGB)
    return img


def label(frame, text):
    """Return a copy of ``frame`` with ``text`` written in its top-left corner."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    ImageDraw.Draw(img).text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(img)


def save_png(frame, path):
    """Write an RGB frame to a PNG file."""
    from PIL import Image

    Image.fromarray(frame).save(path)


def filmstrip(frames, max_frames=8):
    """Stack up to ``max_frames`` frames evenly picked from ``frames`` into one image."""
    idx = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int))
    gap = np.full((4, frames[0].shape[1], 3), 255, dtype=np.uint8)
    rows = []
    for i in idx:
        rows += [frames[i], gap]
    return np.concatenate(rows[:-1], axis=0)
