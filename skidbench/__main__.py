"""``python -m skidbench``: the same command line as the ``skidbench`` script."""

from __future__ import annotations

import sys

from skidbench.bench.cli import main

if __name__ == "__main__":
    sys.exit(main())
