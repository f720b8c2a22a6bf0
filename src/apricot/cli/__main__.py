import sys

from apricot.cli import main

sys.exit(main())
