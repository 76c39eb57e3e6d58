"""The node graph over several hosts: which nodes start here, and how DDS discovers the rest.

``highway-run --nodes sim,controller`` starts part of the graph on this host and expects the
other nodes on the graph, started elsewhere (``highway-run --nodes decision,planner`` on the
other computer, with the same ``ROS_DOMAIN_ID``). Discovery between the hosts is the rmw's:
``ROS_AUTOMATIC_DISCOVERY_RANGE`` (subnet: multicast on the local network; localhost:
no multicast, only this host and the static peers; off: no discovery at all) and
``ROS_STATIC_PEERS`` (addresses contacted by unicast, for hosts multicast does not reach).
No ROS import here: ``graph_watch_node`` watches the graph. See docs/deployment.md.
"""

import os

NODE_NAMES = ('highway_sim', 'dqn_policy', 'trajectory_planner', 'longitudinal_controller')
"""The four nodes of the graph, in the order ``highway-run`` starts them."""

ALIASES = {'sim': 'highway_sim', 'decision': 'dqn_policy', 'planner': 'trajectory_planner',
           'controller': 'longitudinal_controller'}
"""Short names ``--nodes`` takes beside the node names."""

DISCOVERY_RANGES = ('subnet', 'localhost', 'off', 'system_default')
"""Values of ``ROS_AUTOMATIC_DISCOVERY_RANGE`` that rmw_fastrtps (Jazzy) knows, lower case."""

DDS_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                 'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT', 'FASTDDS_BUILTIN_TRANSPORTS',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_IMPLEMENTATION')
"""The environment variables that decide which participants a process discovers."""

SPLIT_START_MARGIN_S = 30.0
"""The simulator's own start deadline lies this far past the runner's wait [s]: the runner
gives up (naming the missing nodes) before the simulator would start without them."""


def parse_nodes(text):
    """The node names of a ``--nodes`` value (comma separated; ``all``: the four nodes).

    Raises ValueError naming the unknown entry. The names come back in starting order.
    """
    wanted = set()
    for item in filter(None, (part.strip() for part in text.split(','))):
        if item == 'all':
            wanted.update(NODE_NAMES)
        elif item in ALIASES or item in NODE_NAMES:
            wanted.add(ALIASES.get(item, item))
        else:
            raise ValueError(f'--nodes: unknown node {item!r} (choose from '
                             f"{', '.join(ALIASES)}, their node names, or all)")
    if not wanted:
        raise ValueError('--nodes: no node given')
    return [name for name in NODE_NAMES if name in wanted]


def parse_static_peers(text):
    """The addresses of a ``--static-peers`` value (separated by ``;`` or ``,``).

    Returns them joined by ``;`` (the format of ``ROS_STATIC_PEERS``); raises ValueError for
    an entry with a port or blanks (the rmw takes host names or IPv4 addresses only: it tries
    the participant ports of the domain on each).
    """
    peers = [p.strip() for p in text.replace(',', ';').split(';') if p.strip()]
    for peer in peers:
        if ' ' in peer or peer.count(':') == 1:
            raise ValueError(f'--static-peers: {peer!r} is not a host name or an IPv4 '
                             'address (no port: the domain decides the ports)')
    return ';'.join(peers)


def parse_discovery_server(text):
    """A ``--discovery-server`` value (``ADDR:PORT`` entries separated by ``;``), checked.

    An empty entry keeps its place (the position of an entry is the server's id, as in
    ``ROS_DISCOVERY_SERVER``). Raises ValueError naming a bad entry.
    """
    entries = [e.strip() for e in text.split(';')]
    for entry in filter(None, entries):
        host, _, port = entry.rpartition(':')
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f'--discovery-server: {entry!r} is not ADDRESS:PORT')
    if not any(entries):
        raise ValueError('--discovery-server: no server given')
    return ';'.join(entries)


def discovery_environment(env, split, discovery_range=None, static_peers=None,
                          discovery_server=None):
    """Set the discovery variables of the graph's environment ``env`` in place; return it.

    ``discovery_range``, ``static_peers`` and ``discovery_server`` (given on the command line)
    win over the environment. Without a range, a graph all on this host keeps discovery on
    localhost (the environment's range, else LOCALHOST), and a ``split`` graph uses the
    environment's range, else SUBNET (ROS's default: the other host must be reachable).
    """
    if discovery_range is not None:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range.upper()
    else:
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET' if split else 'LOCALHOST')
    if static_peers is not None:
        env['ROS_STATIC_PEERS'] = static_peers
    if discovery_server is not None:
        env['ROS_DISCOVERY_SERVER'] = discovery_server
    if env.get('ROS_DISCOVERY_SERVER'):
        # A plain client learns only the endpoints of the topics it uses itself; the simulator
        # checks the decision -> planner link on the graph before its first tick.
        env.setdefault('ROS_SUPER_CLIENT', 'TRUE')
    return env


def check_split_domain(domain_id, environ=None):
    """None if a split graph has a domain that every host can share, else the error line."""
    environ = os.environ if environ is None else environ
    if domain_id is None and not environ.get('ROS_DOMAIN_ID'):
        return ('--nodes starts part of the graph: give every host the same --domain-id '
                '(or ROS_DOMAIN_ID)')
    return None


def discovery_summary(env):
    """One line of the discovery settings in ``env``, for messages."""
    parts = [f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}",
             f"ROS_AUTOMATIC_DISCOVERY_RANGE={env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')}"]
    for name in ('ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'FASTDDS_BUILTIN_TRANSPORTS'):
        if env.get(name):
            parts.append(f'{name}={env[name]}')
    return ', '.join(parts)


def missing_message(missing, local, env, waited_s, seen=()):
    """The error when nodes expected elsewhere did not show up on the graph."""
    here = ','.join(k for k, v in ALIASES.items() if v in missing)
    others = sorted(set(seen) - set(local) - set(missing))
    return (f"highway-run: node(s) {', '.join(sorted(missing))} not on the graph after "
            f'{waited_s:.0f} s ({discovery_summary(env)}); start them on the other host '
            f'(highway-run --nodes {here} with the same domain), and check the network and '
            f'the discovery settings (docs/deployment.md). Started here: {", ".join(local)}; '
            f"other nodes seen: {', '.join(others) or 'none'}")


def add_arguments(parser):
    """The options of ``highway-run`` for a graph over several hosts."""
    parser.add_argument('--nodes', default='all',
                        help='nodes to start here, comma separated (sim, decision, planner, '
                             'controller, or all); the others are expected on the graph, '
                             'started on another host (docs/deployment.md)')
    parser.add_argument('--wait-timeout', type=float, default=60.0,
                        help='with --nodes: how long to wait for the nodes started elsewhere '
                             '[s, wall] before stopping with their names')
    parser.add_argument('--discovery-range', choices=DISCOVERY_RANGES, default=None,
                        help='ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes (default: the '
                             "environment's, else localhost, or subnet with --nodes)")
    parser.add_argument('--static-peers', default=None, metavar='ADDR[;ADDR...]',
                        help='ROS_STATIC_PEERS of the nodes: addresses of the other hosts, '
                             "contacted by unicast (default: the environment's)")
    parser.add_argument('--discovery-server', default=None, metavar='ADDR:PORT[;...]',
                        help='ROS_DISCOVERY_SERVER of the nodes: discover through a Fast DDS '
                             'discovery server (python -m highway_bringup.'
                             "discovery_server_node) instead of multicast (default: the "
                             "environment's)")


def check_arguments(args, parser):
    """Turn the options' text into values; ``parser.error`` naming a bad one."""
    try:
        args.nodes = parse_nodes(args.nodes)
        if args.static_peers is not None:
            args.static_peers = parse_static_peers(args.static_peers)
        if args.discovery_server is not None:
            args.discovery_server = parse_discovery_server(args.discovery_server)
    except ValueError as error:
        parser.error(str(error))
    args.remote = [n for n in NODE_NAMES if n not in args.nodes]
    if not args.wait_timeout > 0:
        parser.error('--wait-timeout must be > 0')
    problem = check_split_domain(args.domain_id) if args.remote else None
    if problem:
        parser.error(problem)


class GraphError(RuntimeError):
    """A graph over several hosts that did not come together (the message says why)."""
