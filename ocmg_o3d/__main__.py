"""``python -m ocmg_o3d``: the ``ocmg-o3d`` command line."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
