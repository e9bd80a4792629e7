"""``python -m torchrl_bv``: the same program as the ``torchrl-bv`` console script."""

import sys

from torchrl_bv.cli import main

if __name__ == "__main__":
    sys.exit(main())
