"""`python -m apricot …`: the same command line as the `apricot` script."""

import sys

from apricot.cli import main

sys.exit(main())
