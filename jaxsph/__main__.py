"""``python -m jaxsph``: the command-line interface without the installed ``jaxsph`` script."""

import sys

from jaxsph.cli import main

sys.exit(main())
