"""`python -m mjx_flipper.eval --help`: the command line of `mjx_flipper.evaluation`.

The library lives in `evaluation` so that `from mjx_flipper import ...` never shadows the
builtin `eval`.
"""

import sys

from mjx_flipper.evaluation import main

if __name__ == "__main__":
  sys.exit(main())
