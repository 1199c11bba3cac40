"""``python -m cabletree.cli``: the ``cabletree`` command."""

import sys

from cabletree.cli.main import main

sys.exit(main())
