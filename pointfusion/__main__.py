"""``python -m pointfusion ...`` (and ``torchrun -m pointfusion train ...``): the ``pointfusion`` command line."""
import sys

from .cli import main

sys.exit(main())
