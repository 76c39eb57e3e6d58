"""``python -m highway_bringup.bag_tools``: the ``highway-bag`` command line."""

import sys

from .cli import main

if __name__ == '__main__':
    sys.exit(main())
