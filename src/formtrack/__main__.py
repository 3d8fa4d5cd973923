"""``python -m formtrack`` runs the command line."""

from formtrack.cli import main

main()
