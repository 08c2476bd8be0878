"""``python -m autopilot``: the autopilot process (see :mod:`autopilot.process`)."""

import sys

from autopilot.process import main

if __name__ == "__main__":
    sys.exit(main())
