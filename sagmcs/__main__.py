"""``python -m sagmcs`` is the ``sagmcs`` console script: the same commands, service ones included
(``services.cli`` imports Ray and gRPC only for the commands that need them)."""

import sys

try:
    from services.cli import main
except ImportError:        # the simulator package alone, without the services package
    from sagmcs.cli import main

sys.exit(main())
