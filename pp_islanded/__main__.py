"""``python -m pp_islanded``: the demo, or ``solve NET.json`` (see :mod:`pp_islanded.cli`)."""

import sys

from pp_islanded.cli import main

if __name__ == "__main__":
    sys.exit(main())
