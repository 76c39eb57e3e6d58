"""The command line ``highway-bag info|metrics|render|compare|reindex``.

Every command that prints figures takes ``--json``: the same figures as JSON on stdout instead
of the text (what ``--json`` means in every highway tool; a file is ``-o``/``--json-file``).
Errors are one line on stderr and exit code 2 (``compare`` exits 1 when the bags differ, like
``cmp``).
"""

import argparse
import json
import sys

from highway_bringup.rosbag import COMPRESSIONS, BagError, BagReader, reindex

from .compare import compare_bags, print_compare
from .info import bag_info, print_info
from .metrics import bag_metrics, print_metrics
from .render import render_episode


JSON_HELP = 'print the figures as JSON on stdout instead of the text'


def build_parser():
    """Command-line options of ``highway-bag``."""
    p = argparse.ArgumentParser(prog='highway-bag',
                                description='Inspect, analyse, render and compare bags.')
    sub = p.add_subparsers(dest='command', required=True)
    s = sub.add_parser('info', help='topics, types, counts, duration, size, compression')
    s.add_argument('bag')
    s.add_argument('--json', action='store_true', help=JSON_HELP)
    s = sub.add_parser('metrics', help='per-episode metrics recomputed from the messages')
    s.add_argument('bag')
    s.add_argument('--json', action='store_true', help=JSON_HELP)
    s = sub.add_parser('render', help='one episode to PNG frames or a GIF')
    s.add_argument('bag')
    s.add_argument('--episode', type=int, default=0, help='episode index (default 0)')
    s.add_argument('-o', '--output', required=True,
                   help='a .gif file, or a directory for PNG frames')
    s.add_argument('--stride', type=int, default=1, help='draw every N-th tick')
    s.add_argument('--fps', type=float, default=5.0, help='GIF frames per second of ticks')
    s = sub.add_parser('compare', help='per-stamp comparison of one topic in two bags')
    s.add_argument('old')
    s.add_argument('new')
    s.add_argument('--topic', default='decision/target')
    s.add_argument('--tol', type=float, default=0.0,
                   help='absolute tolerance on numbers (default 0: exact)')
    s.add_argument('--json', action='store_true', help=JSON_HELP)
    s = sub.add_parser('reindex', help='rewrite an unfinished bag into a complete one')
    s.add_argument('bag')
    s.add_argument('-o', '--output', required=True, help='new bag directory')
    s.add_argument('--compression', choices=COMPRESSIONS, default='zstd')
    return p


def _print_json(data):
    print(json.dumps(data, indent=2, default=lambda v: v.hex() if isinstance(v, bytes)
                     else str(v)))


def run(args):
    """Run one command; returns the exit code."""
    if args.command == 'info':
        info = bag_info(BagReader(args.bag))
        _print_json(info) if args.json else print_info(info)
    elif args.command == 'metrics':
        result = bag_metrics(BagReader(args.bag))
        _print_json(result) if args.json else print_metrics(result)
    elif args.command == 'render':
        written = render_episode(BagReader(args.bag), args.episode, args.output,
                                 stride=args.stride, fps=args.fps)
        print(f'wrote {len(written)} file(s): {written[0]}'
              + (f' .. {written[-1].name}' if len(written) > 1 else ''))
    elif args.command == 'compare':
        result = compare_bags(BagReader(args.old), BagReader(args.new), args.topic, args.tol)
        _print_json(result) if args.json else print_compare(result)
        same = (result['differing'] == 0 and result['only_old'] == 0
                and result['only_new'] == 0)
        return 0 if same else 1
    elif args.command == 'reindex':
        reader = reindex(args.bag, args.output, compression=args.compression)
        print(f'wrote {reader.message_count} messages on {len(reader.topics)} topics to '
              f'{args.output}')
    return 0


def main(argv=None):
    """``highway-bag``: errors are one line on stderr and exit code 2, never a traceback."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except BagError as exc:
        print(f'highway-bag: {exc}', file=sys.stderr)
    except KeyboardInterrupt:
        print('highway-bag: interrupted', file=sys.stderr)
    except Exception as exc:      # a tool for users: one line, never a traceback dump
        text = ' '.join(str(exc).split())[:300]
        print(f'highway-bag: unexpected {type(exc).__name__}: {text}', file=sys.stderr)
    return 2
