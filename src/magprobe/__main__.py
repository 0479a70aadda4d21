"""``python -m magprobe`` is the ``magprobe`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
