"""``python -m magprobe`` is the ``magprobe`` command."""

from .cli import main

if __name__ == "__main__":
    main()
