"""``discovery_server``: a Fast DDS discovery server as a ROS 2 process.

The PyPI wheels of ROS 2 do not ship Fast DDS's ``fastdds discovery`` tool; this does its
job for the graph: a participant configured as a discovery SERVER (by a Fast DDS XML profile
it writes itself) listening on ``--address``:``--port``. Every process of the graph then runs
with ``ROS_DISCOVERY_SERVER=ADDRESS:PORT`` (``highway-run --discovery-server``) and discovers
the others through it, without multicast. ``--server-id`` N is the server's position in that
list (0: the first). See docs/deployment.md.
"""

import argparse
import os
import sys
import tempfile

SERVER_PREFIX = '44.53.{:02x}.5f.45.50.52.4f.53.49.4d.41'
"""GUID prefix of discovery server N, as ``ROS_DISCOVERY_SERVER``'s clients expect it."""


def profile_xml(server_id, address, port):
    """The Fast DDS XML profile of a discovery server (the default participant profile)."""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="highway_discovery_server" is_default_profile="true">
      <rtps>
        <prefix>{SERVER_PREFIX.format(server_id)}</prefix>
        <builtin>
          <discovery_config><discoveryProtocol>SERVER</discoveryProtocol></discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>{address}</address><port>{port}</port></udpv4></locator>
          </metatrafficUnicastLocatorList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def main(argv=None):
    """Entry point of ``discovery_server``: serve until Ctrl-C (SIGINT)."""
    parser = argparse.ArgumentParser(prog='discovery_server', description=__doc__)
    parser.add_argument('--address', required=True,
                        help="this host's IPv4 address that the other hosts reach")
    parser.add_argument('--port', type=int, default=11811, help='UDP port (default 11811)')
    parser.add_argument('--server-id', type=int, default=0,
                        help="the server's position in ROS_DISCOVERY_SERVER (0..255)")
    args, _ = parser.parse_known_args(argv)            # a launch appends --ros-args
    if not 0 < args.port < 65536 or not 0 <= args.server_id < 256:
        parser.error('--port must be 1..65535 and --server-id 0..255')
    with tempfile.NamedTemporaryFile('w', suffix='.xml', delete=False) as f:
        f.write(profile_xml(args.server_id, args.address, args.port))
    # SYSTEM_DEFAULT: the rmw adds nothing to the profile's discovery settings (LOCALHOST, as
    # the project's one-host runs set it, would); a server is not a client of another.
    os.environ.update(FASTRTPS_DEFAULT_PROFILES_FILE=f.name,
                      ROS_AUTOMATIC_DISCOVERY_RANGE='SYSTEM_DEFAULT')
    os.environ.pop('ROS_DISCOVERY_SERVER', None)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init()
    node = rclpy.create_node('discovery_server', enable_rosout=False,
                             start_parameter_services=False)
    print(f'discovery_server: id {args.server_id} on {args.address}:{args.port}', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.unlink(f.name)
    return 0


if __name__ == '__main__':
    sys.exit(main())
