"""``python -m myogen``: the command line."""

from .cli import main

main()
