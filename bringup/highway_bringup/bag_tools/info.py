"""``highway-bag info``: what a bag holds, in the layout of ``ros2 bag info``.

Files, size, duration, start and end, message count, chunk compression, and per topic its
type, count and serialization format.
"""

from datetime import datetime, timezone


def _size_text(n):
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024.0


def _time_text(ns):
    if ns is None:
        return '-'
    t = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
    return f'{t.strftime("%b %d %Y %H:%M:%S.%f")[:-3]} UTC ({ns // 10**9}.{ns % 10**9:09d})'


def bag_info(reader):
    """The figures ``info`` prints, as a dict."""
    meta = reader.metadata or {}
    return {'path': str(reader.path), 'files': [f.name for f in reader.files],
            'size_bytes': reader.size_bytes, 'storage_id': 'mcap',
            'ros_distro': meta.get('ros_distro'), 'version': meta.get('version'),
            'duration_ns': reader.duration_ns, 'start_ns': reader.start_ns,
            'end_ns': reader.end_ns, 'messages': reader.message_count,
            'chunks': reader.chunk_count, 'compression': reader.compression,
            'recovered': reader.recovered,
            'topics': [{'name': t.name, 'type': t.type, 'count': t.count,
                        'serialization_format': 'cdr'}
                       for t in sorted(reader.topics.values())]}


def print_info(info):
    """Print ``info`` in the layout of ``ros2 bag info``."""
    print(f'Files:             {", ".join(info["files"])}')
    print(f'Bag size:          {_size_text(info["size_bytes"])}')
    print(f'Storage id:        {info["storage_id"]}')
    print(f'ROS Distro:        {info["ros_distro"] or "-"}')
    d = info['duration_ns']
    print(f'Duration:          {d // 10**9}.{d % 10**9:09d}s')
    print(f'Start:             {_time_text(info["start_ns"])}')
    print(f'End:               {_time_text(info["end_ns"])}')
    print(f'Messages:          {info["messages"]}')
    print(f'Chunks:            {info["chunks"]} (compression: '
          f'{", ".join(info["compression"]) or "-"})')
    if info['recovered']:
        print('Recovered:         yes (unfinished bag, read up to its last complete chunk)')
    width = max((len(t['name']) for t in info['topics']), default=0)
    for i, t in enumerate(info['topics']):
        label = 'Topic information: ' if i == 0 else ' ' * 19
        print(f'{label}Topic: {t["name"]:<{width}} | Type: {t["type"]} | Count: {t["count"]} '
              f'| Serialization Format: {t["serialization_format"]}')
