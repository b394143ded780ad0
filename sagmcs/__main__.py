import sys

from sagmcs.cli import main

sys.exit(main())
