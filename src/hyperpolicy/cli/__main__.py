"""``python -m hyperpolicy ...`` (also what ``torchrun -m hyperpolicy distill ...`` runs)."""

import sys

from hyperpolicy.cli import main

if __name__ == "__main__":  # guarded: spawned worker processes (vla eval) import the main module
    sys.exit(main())
