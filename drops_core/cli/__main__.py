"""``python -m drops_core.cli``: the ``drops`` console script."""

from drops_core.cli import main

main()
