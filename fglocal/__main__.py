"""``python -m fglocal``: the fglocal command."""

import sys

from fglocal.cli.main import main

sys.exit(main())
