"""``highway-bag render``: one recorded episode drawn by the simulator's own renderer.

Each tick becomes a :class:`highway_common.world.WorldState` of one environment (built by
``highway_ros.traffic.world_of``, as the graph's nodes rebuild it from the same messages) and
is drawn by :func:`sim_node.render.render_frame` with the path of ``planning/trajectory``
(recovered by ``highway_ros.conversions.path_of_msg``; a straight line where none was
recorded), as PNG frames in a directory or as one GIF.
"""

import pathlib

import numpy as np

from highway_bringup.rosbag import BagError

from .ticks import episodes_of, load_ticks, scenario_params


def tick_world(tick, scenario):
    """A one-environment WorldState of a decoded tick."""
    from highway_common.world import VEH_LENGTH, VEH_VDES, VEH_VX, VEH_WIDTH, VEH_X, VEH_Y
    from highway_ros.traffic import world_of

    objects = tick.get('objects') or {}
    ids = objects.get('id', np.zeros(0)).astype(int)
    n = int(ids.max()) + 1 if ids.size else 1
    vehicles, present = np.zeros((n, 6)), np.zeros(n, dtype=bool)
    if ids.size:
        columns = {VEH_X: 'x', VEH_Y: 'y', VEH_VX: 'vx', VEH_VDES: 'v_desired',
                   VEH_LENGTH: 'length', VEH_WIDTH: 'width'}
        defaults = {'v_desired': objects.get('vx'), 'length': scenario.vehicle_length_m,
                    'width': scenario.vehicle_width_m}
        for column, name in columns.items():
            vehicles[ids, column] = objects.get(name, defaults.get(name))
        present[ids] = True
    target = tick['path'][1:] if 'path' in tick else tick['ego'][:2]
    return world_of(tick['ego'], vehicles, present, target, scenario.vehicle_length_m,
                    scenario.vehicle_width_m, step=int(tick['values']['step']))


def _frames(episode, items):
    """The labelled RGB frames of an episode's ticks."""
    from highway_common.path import QuinticPath
    from sim_node.render import label, render_frame

    frames = []
    for _, tick in items:
        scenario = scenario_params(tick['scenario'])
        path = (tick['path'][0] if 'path' in tick
                else QuinticPath.straight([tick['ego'][0]], [tick['ego'][1]]))
        frame = render_frame(tick_world(tick, scenario), scenario, path, 0)
        text = (f'episode {episode}  step {tick["values"]["step"]}  {tick["status"]}  '
                f'v {tick["ego"][2] * 3.6:.0f} km/h')
        frames.append(label(frame, text))
    return frames


def save_frames(frames, out, frame_ms):
    """Write ``frames`` to ``out``: a ``.gif`` file, else a directory of ``frame_NNNN.png``."""
    from PIL import Image

    out = pathlib.Path(out)
    images = [Image.fromarray(f) for f in frames]
    try:
        if out.suffix.lower() == '.gif':
            out.parent.mkdir(parents=True, exist_ok=True)
            images[0].save(out, save_all=True, append_images=images[1:], loop=0,
                           duration=frame_ms)
            return [out]
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for i, img in enumerate(images):
            written.append(out / f'frame_{i:04d}.png')
            img.save(written[-1])
        return written
    except OSError as exc:
        raise BagError(f'cannot write {out}: {exc.strerror or exc}') from None


def render_episode(reader, episode, out, stride=1, fps=5.0):
    """Draw episode ``episode`` to ``out``: a ``.gif`` file or a directory of PNG frames."""
    groups = episodes_of(load_ticks(reader, with_path=True))
    if episode not in groups:
        raise BagError(f'{reader.path}: no episode {episode} (the bag has episodes '
                       f'{", ".join(str(k) for k in groups)})')
    stride = max(1, int(stride))
    items = [(s, t) for s, t in groups[episode] if 'ego' in t][::stride]
    if not items:
        raise BagError(f'{reader.path}: episode {episode} has no ego/odometry messages')
    return save_frames(_frames(episode, items), out, int(round(1000.0 * stride / fps)))
