"""``python -m sagmcs`` runs the installed ``sagmcs`` console script (the project's entry point,
service commands included), or the simulator's own CLI where the project is not installed."""

import sys
from importlib.metadata import entry_points

scripts = entry_points(group="console_scripts", name="sagmcs")
if scripts:
    main = next(iter(scripts)).load()
else:
    from sagmcs.cli import main

sys.exit(main())
