"""``python -m graspkit`` runs the command-line interface."""

from graspkit.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
