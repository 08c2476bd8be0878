"""``python -m gcs_tools.web``: the same as ``gcs-web``."""

import sys

from gcs_tools.web.server import main

sys.exit(main())
