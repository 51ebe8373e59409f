"""``python -m hwsim`` is the ``hwsim`` command."""

import sys

from .cli import main

sys.exit(main())
