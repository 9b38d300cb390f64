"""``python -m armtraj.cli``: the same as the `armtraj` console script."""

import sys

from armtraj.cli.app import main

sys.exit(main())
