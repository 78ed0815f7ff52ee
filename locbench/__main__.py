"""`python -m locbench` is the `locbench` command."""

import sys

from locbench.cli import main

sys.exit(main())
