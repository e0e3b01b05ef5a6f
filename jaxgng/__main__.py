"""``python -m jaxgng``: the command line (``jaxgng.cli``)."""

import sys

from jaxgng.cli import main

sys.exit(main())
