"""``python -m services``: the ``echo-hri`` command line, for when the script is not on PATH."""

from services.cli import main

main()
