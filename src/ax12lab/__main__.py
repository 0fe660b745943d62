"""``python -m ax12lab``."""

from ax12lab.cli import main

main()
