"""Two "hosts" on one machine: a pair of network namespaces joined by a veth link.

Each namespace has its own interfaces, loopback and routes, so DDS in one of them reaches the
other only over the veth link, as it would reach another computer over a cable: multicast
goes only where the discovery range lets it, static peers are contacted by unicast. The
split-graph test and ``bench/split_graph.py`` run the simulator and controller in one and the
decision node and planner in the other. Needs root and iproute2 (``ip``).
"""

import contextlib
import dataclasses
import os
import shutil
import subprocess

SUBNET_PREFIX = '10.231.0.'
"""The /30 of the link: host a is ``.1``, host b is ``.2`` (private; the namespaces are
isolated, so it collides with no network of the machine)."""


@dataclasses.dataclass(frozen=True)
class HostPair:
    """The two namespaces, their link's interface names and their addresses."""

    names: tuple
    interfaces: tuple
    addresses: tuple

    def command(self, host, argv):
        """``argv`` run inside namespace ``host`` (0 or 1)."""
        return ['ip', 'netns', 'exec', self.names[host], *argv]

    def link_bytes(self, host):
        """Bytes received so far on ``host``'s end of the link."""
        result = subprocess.run(self.command(host, ['cat', f'/sys/class/net/'
                                                    f'{self.interfaces[host]}/statistics/'
                                                    'rx_bytes']),
                                capture_output=True, text=True, check=True)
        return int(result.stdout)


def unavailable_reason():
    """None where namespaces can be made here, else why not (for a test's skip)."""
    if not hasattr(os, 'geteuid') or os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return "iproute2's ip is not installed"
    return None


def _ip(*args, check=True):
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check)


@contextlib.contextmanager
def host_pair(tag=None):
    """Create the two namespaces and their link; remove them on leaving, also after errors.

    ``tag`` (default: this process's id) keeps the names apart from other runs'. Raises
    RuntimeError with ``ip``'s message where the kernel refuses (e.g. no CAP_SYS_ADMIN).
    """
    tag = str(os.getpid() if tag is None else tag)
    names = (f'hw{tag}a', f'hw{tag}b')
    interfaces = (f'hw{tag}va'[:15], f'hw{tag}vb'[:15])
    addresses = (SUBNET_PREFIX + '1', SUBNET_PREFIX + '2')
    try:
        for name in names:
            _ip('netns', 'add', name)
        _ip('link', 'add', interfaces[0], 'type', 'veth', 'peer', 'name', interfaces[1])
        for name, interface, address in zip(names, interfaces, addresses):
            _ip('link', 'set', interface, 'netns', name)
            _ip('-n', name, 'addr', 'add', f'{address}/30', 'dev', interface)
            _ip('-n', name, 'link', 'set', interface, 'up')
            _ip('-n', name, 'link', 'set', 'lo', 'up')
    except subprocess.CalledProcessError as error:
        _remove(names, interfaces)
        raise RuntimeError(f"ip {' '.join(error.cmd[1:])}: {error.stderr.strip()}") from None
    try:
        yield HostPair(names, interfaces, addresses)
    finally:
        _remove(names, interfaces)


def _remove(names, interfaces):
    """Delete the namespaces (and so the link ends inside them), and a link left outside."""
    for name in names:
        _ip('netns', 'del', name, check=False)
    _ip('link', 'del', interfaces[0], check=False)     # if it never left this namespace
