"""``python -m cartpole_ros.cli``: the same as the ``cartpole`` command."""

import sys

from cartpole_ros.cli.main import main

sys.exit(main())
