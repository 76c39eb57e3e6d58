"""What the test scripts share: the JSON file they leave for the test, and their clean exit."""

import json
import os


def finish(node, out, rows, line):
    """Write ``rows`` to ``out`` as JSON, print ``line``, end the node and rclpy; returns 0.

    The file appears complete (written aside, then renamed): the test may read it at once.
    """
    import rclpy

    with open(out + '.part', 'w') as f:
        json.dump(rows, f)
    os.replace(out + '.part', out)
    print(line, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0
